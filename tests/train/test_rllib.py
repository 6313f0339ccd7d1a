"""Ray RLlib training (``train.rllib``), the ``RLlibPolicy`` that acts from its checkpoints, and
their command-line and registry glue.

One short run (2 pairs, 2 env runners, 3 iterations, about 30 s on 2 cores) serves the tests.
Its episodes end with a UAV docking on the step that reaches ``max_cycles``: residual mode with
scale 0 runs the nominal controller exactly, and env runner k starts from seed SEED + k, for
which the plain env is checked first. With the old flags (a UAV that docks on the last step
terminated but not truncated) RLlib saw no end of the episode and its next step failed with
"the episode is over (no active agents)", so later iterations sampled 0 env steps.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("ray.rllib")

import aeroground_env
from agents import NominalPolicy
from agents.registry import make_policy
from agents.rllib_policy import MODULE_IDS, MODULES_DIR, RLlibPolicy, module_of
from shields import CBFShield, ShieldConfig
from train.cli import policy_list
from train.rllib import RLlibConfig, train

PAIRS, SEED, LAST = 2, 17, 45
"""Seeds 18 and 19 (env runners 1 and 2): under the nominal controller a UAV docks on step 45."""
ENV = {"n_pairs": PAIRS, "uav_model": "kinematic", "stop_when_landed": False,
       "max_cycles": LAST, "landing_time": 0.0}


def shielded_env() -> CBFShield:
    return CBFShield(aeroground_env.parallel_env(**ENV), ShieldConfig())


@pytest.mark.parametrize("seed", [SEED + 1, SEED + 2])
def test_plain_env_episode_ends_with_a_docking_on_the_last_step(seed: int) -> None:
    env = shielded_env()
    policy = NominalPolicy(env)
    obs, _ = env.reset(seed=seed)
    for _ in range(LAST):
        obs, _, terminated, truncated, _ = env.step(policy.act(obs))
    docked = [a for a, done in terminated.items() if done and a.startswith("uav")]
    assert docked, "no UAV docks on the last step"
    assert all(truncated.values()), "every agent acting on the last step must be truncated"
    assert env.agents == []


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory):
    config = RLlibConfig(
        pairs=PAIRS, uav_model="kinematic", iterations=3, train_batch_size=2 * LAST,
        minibatch_size=64, num_epochs=2, residual=0.0, env_runners=2, seed=SEED,
        max_cycles=LAST, landing_time=0.0, landing_time_jitter=0.0, stop_when_landed=False,
        checkpoint_every=2, out=str(tmp_path_factory.mktemp("rllib")))
    return train(config)


def test_two_module_ppo_samples_in_every_iteration(trained) -> None:
    assert trained.iterations == 3
    assert len(trained.env_steps_per_iteration) == 3
    assert all(steps > 0 for steps in trained.env_steps_per_iteration), \
        trained.env_steps_per_iteration
    assert all(h.agent_steps > 0 for h in trained.history)
    first = trained.history[0]
    # both env runners finished their seeded episode, 45 steps long, with 3 of 4 UAVs docked
    assert first.episodes == 2
    assert first.scalars["aeroground/episode/length"] == LAST
    assert first.scalars["aeroground/episode/landing_rate"] == pytest.approx(0.75)
    assert first.scalars["aeroground/shield/active_rows_mean"] > 0
    assert trained.episodes >= 6


def test_outputs_checkpoints_tensorboard_and_result(trained) -> None:
    out = Path(trained.config.out)
    assert trained.checkpoint == str(out / "final")
    assert [Path(p).name for p in trained.checkpoints] == ["iter_0002"]
    for kind in MODULE_IDS:
        assert (Path(trained.checkpoint) / MODULES_DIR / kind).is_dir()
    assert list((out / "tb").glob("events.out.tfevents.*"))
    saved = json.loads((out / "rllib_result.json").read_text())
    assert saved["env_steps_per_iteration"] == list(trained.env_steps_per_iteration)
    assert RLlibConfig.from_dict(saved["config"]) == trained.config


def test_rllib_policy_acts_for_every_agent(trained) -> None:
    env = shielded_env()
    policy = RLlibPolicy.load(trained.checkpoint, env)
    obs, _ = env.reset(seed=3)
    for _ in range(3):
        actions = policy.act(obs)
        assert set(actions) == set(obs)
        for agent, action in actions.items():
            assert env.action_space(agent).contains(action), (agent, action)
        obs, *_ = env.step(actions)
    # the modules themselves (not only the residual's nominal part): batched, deterministic
    names = sorted(obs)
    for kind, dim in zip(MODULE_IDS, (3, 2), strict=True):
        batch = np.stack([obs[a] for a in names if module_of(a) == kind])
        mean = policy.act_module(kind, batch)
        assert mean.shape == (len(batch), dim) and mean.dtype == np.float32
        assert np.all(np.abs(mean) <= 1.0)
        np.testing.assert_array_equal(mean, policy.act_module(kind, batch))


def test_make_policy_and_cli_accept_rllib_paths(trained, monkeypatch) -> None:
    env = shielded_env()
    assert isinstance(make_policy(f"rllib:{trained.checkpoint}", env), RLlibPolicy)
    final = Path(trained.checkpoint)
    monkeypatch.chdir(final.parent)  # a relative path ("URI has empty scheme" before)
    assert isinstance(make_policy(f"rllib:{final.name}", env), RLlibPolicy)
    assert policy_list(f"nominal,ppo,rllib:{trained.checkpoint}")[-1].startswith("rllib:")
    with pytest.raises(FileNotFoundError):
        make_policy(f"rllib:{trained.checkpoint}/nowhere", env)


def test_env_runners_restart_on_a_cluster_only() -> None:
    """A local run does not restart failed env runners (Ray's max_restarts 0: no error-level
    "max_restarts > 0" line from its core worker at start); on a cluster RLlib's restarts stay."""
    from train.rllib import algorithm_config

    assert algorithm_config(RLlibConfig()).restart_failed_env_runners is False
    assert algorithm_config(RLlibConfig(address="auto")).restart_failed_env_runners is True


def test_a_local_run_waits_for_its_env_runners_samples() -> None:
    """No sample timeout on a local Ray (RLlib's 60 s dropped whole iterations' samples on a
    loaded machine and the run stopped); RLlib's own on a cluster."""
    from train.rllib import algorithm_config

    assert algorithm_config(RLlibConfig()).sample_timeout_s is None
    assert algorithm_config(RLlibConfig(address="auto")).sample_timeout_s == 60.0


def test_bad_values_are_refused() -> None:
    import argparse

    with pytest.raises(argparse.ArgumentTypeError):
        policy_list("nominal,rllib:")
    with pytest.raises(ValueError, match="env_runners"):
        RLlibConfig(env_runners=-1)
    with pytest.raises(ValueError, match="envs_per_runner"):
        RLlibConfig(envs_per_runner=0)
    with pytest.raises(ValueError, match="pairs"):
        RLlibConfig(pairs=0)
    with pytest.raises(ValueError, match="residual"):
        RLlibConfig(residual=-1.0)
    with pytest.raises(ValueError, match="car_0"):
        module_of("car_0")


def test_cli_rllib_engine_without_ray_is_a_one_line_error(monkeypatch, capsys) -> None:
    import importlib.util

    from train import cli

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name.split(".")[0] == "ray" else real(name, *a))
    assert cli.main(["train", "--engine", "rllib", "--iterations", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "ray" in err


def test_no_cluster_at_the_address_is_a_one_line_error(monkeypatch, capsys) -> None:
    import ray

    from train import cli

    def refuse(*args, **kwargs):
        raise ConnectionError("Could not find any running Ray instance")

    monkeypatch.setattr(ray, "is_initialized", lambda: False)
    monkeypatch.setattr(ray, "init", refuse)
    assert cli.main(["train", "--engine", "rllib", "--iterations", "1", "--address",
                     "auto"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "no Ray cluster at 'auto'" in err


def test_ctrl_c_during_start_up_is_a_clean_stop(monkeypatch, capsys, tmp_path) -> None:
    """Building the algorithm takes about 20 s: a SIGINT there stops with the CLI's one line
    and the signal's exit status, not a traceback."""
    from train import cli, rllib

    class Slow:
        def build_algo(self):
            raise KeyboardInterrupt

    monkeypatch.setattr(rllib, "start_ray", lambda config: False)
    monkeypatch.setattr(rllib, "algorithm_config", lambda config: Slow())
    assert cli.main(["train", "--engine", "rllib", "--iterations", "2", "--out",
                     str(tmp_path / "run")]) == 130
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "stopped by SIGINT at start-up, 0/2 iterations" in err


def test_the_progress_bar_counts_iterations_with_steps_landing_and_collisions() -> None:
    from train.rllib import IterationStats, _advance, _progress
    from train.rllib_metrics import Totals

    bar = _progress(RLlibConfig(iterations=5), first=3)  # a run resumed after 2 iterations
    totals = Totals(landing_rate=0.5)
    totals.collisions["AA"] = 2.0
    _advance(bar, [IterationStats(3, 400, 1600, 2, 1.0, {})], totals)
    assert (bar.n, bar.total) == (3, 5)
    assert bar.postfix == "env_steps=400, landing=0.50, collisions=2"
    bar.close()
    assert _progress(RLlibConfig(progress_bar=False), first=1).disable


@pytest.mark.parametrize(("runners", "copies"), [(1, 1), (2, 1), (1, 4), (3, 4)])
def test_every_env_copy_of_every_runner_starts_from_its_own_seed(runners: int,
                                                                  copies: int) -> None:
    """RLlib seeds copy i of runner k with seed + k + i; with the offset every copy of every
    runner gets its own seed, seed + 1 .. seed + K E (E = 1: RLlib's seeds unchanged)."""
    from train.rllib import seed_offset

    seeds = [SEED + k + i + seed_offset(k, copies) for k in range(1, runners + 1)
             for i in range(copies)]
    assert sorted(seeds) == list(range(SEED + 1, SEED + 1 + runners * copies))
    assert seed_offset(0, copies) == 0  # the driver's local runner: seed .. seed + E - 1


def test_the_rllib_env_copy_resets_from_its_offset_seed() -> None:
    from ray.rllib.env.env_context import EnvContext

    from train.rllib import make_rllib_env, seed_offset

    config = RLlibConfig(pairs=PAIRS, uav_model="kinematic", envs_per_runner=3)
    env = make_rllib_env(EnvContext({"config": config}, worker_index=2))
    obs, _ = env.reset(seed=SEED)
    plain = make_rllib_env(EnvContext({"config": RLlibConfig(pairs=PAIRS, uav_model="kinematic")},
                                      worker_index=2))
    offset = seed_offset(2, 3)
    assert offset == 2
    expected, _ = plain.reset(seed=SEED + offset)
    for agent, value in expected.items():
        np.testing.assert_array_equal(obs[agent], value)
    other, _ = plain.reset(seed=SEED)
    assert any(not np.array_equal(other[a], obs[a]) for a in obs)


def test_rewards_are_scaled_as_the_sb3_path_scales_them() -> None:
    """ScaledRewards gives the ReturnScaler's rewards (VecNormalize's, test_return_scaling) over
    the copy's possible agents, through a docking (the docked UAV leaves the dicts) and the
    episode's end; make_rllib_env adds it unless normalize_reward is off."""
    from train.return_scaling import ReturnScaler
    from train.rllib import ScaledRewards, make_rllib_env
    from train.training_env import make_env

    config = RLlibConfig(pairs=PAIRS, uav_model="kinematic", landing_time=0.5,
                         landing_time_jitter=0.0, max_cycles=80, stop_when_landed=False)
    raw, scaled = make_env(config.train_config()), ScaledRewards(
        make_env(config.train_config()), 0.9)
    scaler, nominal = ReturnScaler(0.9), NominalPolicy(raw)
    obs, _ = raw.reset(seed=SEED)
    scaled.reset(seed=SEED)
    names, docked_mid = raw.possible_agents, False
    while raw.agents:
        actions = nominal.act(obs)
        obs, rewards, term, trunc, _ = raw.step(actions)
        _, got, *_ = scaled.step(actions)
        r = np.array([rewards.get(a, 0.0) for a in names])
        ended = np.array([a not in rewards or term[a] or trunc[a] for a in names])
        expected = dict(zip(names, scaler(r, ended).tolist(), strict=True))
        assert set(got) == set(rewards)
        for agent, value in got.items():
            assert value == pytest.approx(expected[agent], rel=1e-12)
        docked_mid |= 0 < len(raw.agents) < len(names)
    assert docked_mid  # a UAV docked and left the dicts while the others went on
    assert isinstance(make_rllib_env({"config": config}).par_env, ScaledRewards)
    off = RLlibConfig(pairs=PAIRS, uav_model="kinematic", normalize_reward=False)
    assert not isinstance(make_rllib_env({"config": off}).par_env, ScaledRewards)
    with pytest.raises(ValueError, match="normalize_reward must be a bool"):
        RLlibConfig(normalize_reward="on")
    saved = RLlibConfig().as_dict()
    assert RLlibConfig.from_dict(saved).normalize_reward is True
    del saved["normalize_reward"]  # a run saved before the scaling: resumed unscaled, as it ran
    assert RLlibConfig.from_dict(saved).normalize_reward is False
