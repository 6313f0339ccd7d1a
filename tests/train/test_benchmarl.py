"""The BenchMARL engine: the task's specs and mask-aware metrics, MAPPO / IPPO / MASAC training
runs and their policies in ``compare``. Needs BenchMARL (``make test-benchmarl`` runs this file
in .venv-benchmarl; in the main environment it is skipped)."""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("benchmarl")

from torchrl.envs import TransformedEnv  # noqa: E402
from torchrl.envs.utils import check_env_specs  # noqa: E402

import aeroground_env  # noqa: E402
from agents import NominalPolicy  # noqa: E402
from agents.registry import make_policy  # noqa: E402
from shields import CBFShield  # noqa: E402
from train.benchmarl_config import BenchmarlConfig  # noqa: E402
from train.benchmarl_engine import (  # noqa: E402
    GROUPS,
    METRICS_KEY,
    AeroGroundTask,
    train,
)
from train.cli import main  # noqa: E402

pytestmark = pytest.mark.filterwarnings("ignore:PettingZoo in TorchRL is tested:UserWarning")


def _task_env(config: BenchmarlConfig) -> TransformedEnv:
    """The env BenchMARL collects from: the task's env with the task's transforms."""
    task = AeroGroundTask.PAIRS.get_task(config={"benchmarl_config": config.as_dict()})
    env = task.get_env_fun(num_envs=1, continuous_actions=True, seed=0, device="cpu")()
    return TransformedEnv(env, task.get_env_transforms(env)[0]), task


def _nominal(env: TransformedEnv, n: int):
    """A TorchRL policy from the nominal controller (every agent, docked ones too)."""
    nominal = NominalPolicy(aeroground_env.parallel_env(n_pairs=n))

    def act(td):
        for group, dim in (("uav", 3), ("ugv", 2)):
            obs = td[group, "observation"]  # (copies, n, D)
            actions = nominal.act_matrix(obs.reshape(-1, obs.shape[-1]).numpy())[:, :dim]
            td[group, "action"] = torch.as_tensor(actions).reshape(*obs.shape[:-1], dim)
        return td

    return act


def test_task_specs_and_groups() -> None:
    config = BenchmarlConfig(pairs=3, max_cycles=40)
    env, task = _task_env(config)
    check_env_specs(env, seed=0)
    assert {g: len(a) for g, a in task.group_map(env).items()} == {"uav": 3, "ugv": 3}
    spec = task.info_spec(env)
    for group in GROUPS:  # the infos sit under METRICS_KEY, out of BenchMARL's own averaging
        assert list(spec[group].keys()) == [METRICS_KEY]
        assert "shield_intervention" in spec[group, METRICS_KEY]
        assert list(task.observation_spec(env)[group].keys()) == ["observation"]
    assert task.max_steps(env) == 40 and task.supports_continuous_actions()


def test_log_info_counts_the_agents_that_acted() -> None:
    """The nominal controller docks every UAV: landings count each once, landing_time is the
    mean over the docking steps (finite), and the means leave out docked agents' zeros;
    BenchMARL's mask-blind mean of the same entries would be NaN and pulled toward 0."""
    n = 3
    config = BenchmarlConfig(pairs=n, landing_time=0.5, landing_time_jitter=0.0, max_cycles=150,
                             stop_when_landed=False)  # docked UAVs stay in the batch
    env, task = _task_env(config)
    td = env.rollout(150, policy=_nominal(env, n), break_when_any_done=True)
    logged = task.log_info(td)
    assert logged["collection/landings"] == n
    assert logged["collection/collisions"] == 0
    info = td["next", "uav", METRICS_KEY]
    acted = td["uav", "mask"]
    times = info["landing_time"][acted & ~torch.isnan(info["landing_time"])]
    assert len(times) == n
    assert logged["collection/uav/info/landing_time"] == pytest.approx(float(times.mean()))
    assert math.isnan(float(info["landing_time"].mean()))  # what BenchMARL would log
    error = info["tracking_error"].double()
    assert logged["collection/uav/info/tracking_error"] == pytest.approx(
        float(error[acted].mean()))
    assert (~acted).sum() != 0  # docked UAVs were in the batch ...
    assert float(error[acted].mean()) > float(error.mean())  # ... and would pull the mean down
    assert "collection/uav/info/shield_speed_cap" not in logged  # no cap: not logged as NaN


@pytest.mark.parametrize(("algorithm", "backend"), [("mappo", "batched"), ("masac", "per_copy")])
def test_train_writes_a_policy_that_compare_loads(algorithm: str, backend: str,
                                                  tmp_path: Path) -> None:
    config = BenchmarlConfig(algorithm=algorithm, pairs=2, frames=400, n_envs=2,
                             vec_backend=backend, frames_per_batch=200, minibatch_size=100,
                             minibatch_iters=2, max_cycles=50, progress_bar=False,
                             out=str(tmp_path))
    result = train(config)
    assert (result.iterations, result.frames, result.agent_steps) == (2, 400, 1600)
    saved = json.loads((tmp_path / "benchmarl_result.json").read_text())
    assert saved["config"]["algorithm"] == algorithm
    scalars = next(Path(result.experiment_folder).rglob("collection_landings.csv"))
    assert len(scalars.read_text().splitlines()) == 2  # one row per iteration
    env = CBFShield(aeroground_env.parallel_env(n_pairs=2, max_cycles=30))
    policy = make_policy(f"benchmarl:{result.policy_dir}", env)
    obs, _ = env.reset(seed=1)
    for _ in range(30):
        actions = policy.act(obs)
        assert set(actions) == set(obs)
        for name, a in actions.items():
            assert a.shape == ((3,) if name.startswith("uav") else (2,))
            assert np.all(np.abs(a) <= 1.0)
        obs, *_ = env.step(actions)
        if not env.agents:
            break
    with pytest.raises(ValueError, match="trained for n_pairs = 2"):
        make_policy(f"benchmarl:{tmp_path}", aeroground_env.parallel_env(n_pairs=3))


def test_cli_trains_ippo_and_compare_runs_it(tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "ippo"
    assert main(["train", "--engine", "benchmarl", "--algorithm", "ippo", "--pairs", "2",
                 "--timesteps", "800", "--n-envs", "4", "--frames-per-batch", "200",
                 "--batch-size", "400",
                 "--n-epochs", "1", "--max-cycles", "50", "--progress-bar", "off",
                 "--out", str(out), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["frames"] == 200 and result["config"]["algorithm"] == "ippo"
    # torchrl's INFO lines go to the real stdout (its handler's stream), past capsys: --json
    # stays one JSON object only if they are off
    assert logging.getLogger("torchrl").getEffectiveLevel() >= logging.WARNING
    assert main(["compare", "--pairs", "2", "--episodes", "1", "--max-cycles", "40",
                 "--policies", f"nominal,ppo,benchmarl:{out}", "--shield", "on", "--jobs", "1",
                 "--out", str(tmp_path / "cmp")]) == 0
    table = (tmp_path / "cmp" / "compare.md").read_text()  # the SB3 policy beside it
    assert f"benchmarl:{out}, shield on" in table and "| ppo, shield on" in table


def test_speed_benchmark_trains_both_backends_on_one_budget() -> None:
    from benchmarks.benchmarl_speed import BACKENDS, measure

    out = measure(pairs=2, n_envs=2, agent_steps=500, steps_per_batch=16)
    steps = {out[b]["agent_steps"] for b in BACKENDS}
    # 500 agent-steps of 4 agents: 125 env steps, 4 whole batches of 16 steps of 2 copies
    assert steps == {4 * 32 * 4}
    assert out["ratio"] == pytest.approx(out["batched"]["agent_steps_per_s"]
                                         / out["per_copy"]["agent_steps_per_s"], rel=0.01)


def test_rewards_are_scaled_as_the_sb3_path_scales_them() -> None:
    """ReturnScaling gives the ReturnScaler's rewards (VecNormalize's, test_return_scaling) of
    both groups, one stream, through episode ends; normalize_reward=False leaves it out."""
    from torchrl.envs import TransformedEnv

    from train.benchmarl_engine import ReturnScaling
    from train.return_scaling import ReturnScaler
    from train.torchrl_vec import training_torchrl_env

    config = BenchmarlConfig(pairs=2, n_envs=2, frames_per_batch=64, minibatch_size=32,
                             max_cycles=25)
    raw = training_torchrl_env(config.train_config(), 2, seed=0)
    scaled = TransformedEnv(training_torchrl_env(config.train_config(), 2, seed=0),
                            ReturnScaling(0.9))
    scaler = ReturnScaler(0.9)
    td_raw, td_scaled = raw.reset(), scaled.reset()
    act = _nominal(raw, 2)
    ends = 0
    for _ in range(60):
        act(td_raw)
        for group in GROUPS:
            td_scaled[group, "action"] = td_raw[group, "action"].clone()
        out_raw, td_raw = raw.step_and_maybe_reset(td_raw)
        out_scaled, td_scaled = scaled.step_and_maybe_reset(td_scaled)
        rewards = torch.cat([out_raw["next", g, "reward"] for g in GROUPS], dim=-2)
        dones = torch.cat([out_raw["next", g, "done"] for g in GROUPS], dim=-2)
        expected = scaler(rewards.numpy(), dones.numpy())
        got = torch.cat([out_scaled["next", g, "reward"] for g in GROUPS], dim=-2)
        np.testing.assert_allclose(got.numpy(), expected, rtol=1e-6)
        ends += int(out_raw["next", "done"].sum())
    assert ends >= 2  # the returns went through episode ends (max_cycles 25)
    task = AeroGroundTask.PAIRS.get_task(config={"benchmarl_config": {
        **config.as_dict(), "normalize_reward": False}})
    assert not any(isinstance(t, ReturnScaling) for t in task.get_env_transforms(raw))


@pytest.mark.parametrize("normalize", [True, False])
def test_ppo_losses_standardize_advantages_as_configured(normalize: bool, tmp_path: Path,
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    from benchmarl.experiment import Experiment

    seen: list[bool] = []
    run = Experiment.run

    def recording_run(self: Experiment) -> None:
        seen.extend(loss.normalize_advantage for loss in self.losses.values())
        run(self)

    monkeypatch.setattr(Experiment, "run", recording_run)
    train(BenchmarlConfig(pairs=2, frames=64, n_envs=2, frames_per_batch=64, minibatch_size=32,
                          minibatch_iters=1, max_cycles=30, progress_bar=False,
                          normalize_advantage=normalize, out=str(tmp_path)))
    assert seen == [normalize, normalize]  # the uav and ugv groups' ClipPPOLoss
