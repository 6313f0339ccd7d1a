"""Checkpoints of the learned policies: loading, acting, the saved observation layout."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import aeroground_env
from aeroground_env.observations import LAYOUT
from agents import PPOPolicy
from agents.learned import METADATA_ENTRY
from agents.registry import SHIPPED_CHECKPOINT, SHIPPED_CHECKPOINTS
from shields import CBFShield
from train.rollout import run_episode


def _observations(n_pairs: int = 2, seed: int = 3, **overrides):
    env = CBFShield(aeroground_env.parallel_env(n_pairs=n_pairs, **overrides))
    obs, _ = env.reset(seed=seed)
    return env, obs


def _with_metadata(path: Path, change) -> Path:
    """A copy of the shipped checkpoint at ``path`` whose ``aeroground.json`` is
    ``change(metadata)``; every other entry is copied byte for byte."""
    with zipfile.ZipFile(SHIPPED_CHECKPOINT) as src, zipfile.ZipFile(path, "w") as dst:
        for info in src.infolist():
            data = src.read(info)
            if info.filename == METADATA_ENTRY:
                data = json.dumps(change(json.loads(data))).encode()
            dst.writestr(info, data)
    return path


def test_the_shipped_checkpoint_records_the_layout_and_acts_for_every_agent() -> None:
    with zipfile.ZipFile(SHIPPED_CHECKPOINT) as archive:
        meta = json.loads(archive.read(METADATA_ENTRY))
    assert meta["observation_layout"] == LAYOUT.as_dict()
    env, obs = _observations(n_pairs=3)
    policy = PPOPolicy.load(SHIPPED_CHECKPOINT, env=env)
    actions = policy.act(obs)
    assert set(actions) == set(obs)
    assert actions["uav_0"].shape == (3,) and actions["ugv_0"].shape == (2,)
    assert all(np.all(np.abs(a) <= 1.0) for a in actions.values())
    batch = np.stack(list(obs.values()))
    assert policy.act_matrix(batch).shape == (len(batch), 3)


def test_a_checkpoint_of_another_layout_is_refused_naming_the_field(tmp_path) -> None:
    def swap(meta):
        fields = meta["observation_layout"]["fields"]
        fields["setpoint_rel"], fields["setpoint_vel"] = fields["setpoint_vel"], fields[
            "setpoint_rel"]
        return meta

    moved = _with_metadata(tmp_path / "moved.zip", swap)
    with pytest.raises(ValueError, match=r"moved\.zip.*'setpoint_rel'"):
        PPOPolicy.load(moved)


def test_a_checkpoint_without_a_layout_entry_uses_the_current_layout(tmp_path) -> None:
    def strip(meta):
        return {k: v for k, v in meta.items() if k != "observation_layout"}

    old = PPOPolicy.load(_with_metadata(tmp_path / "old.zip", strip))
    _, obs = _observations(n_pairs=3)
    expected = PPOPolicy.load(SHIPPED_CHECKPOINT).act(obs)
    for name, action in old.act(obs).items():
        np.testing.assert_array_equal(action, expected[name])


def test_save_writes_the_layout_and_round_trips(tmp_path) -> None:
    policy = PPOPolicy.load(SHIPPED_CHECKPOINT)
    copy = policy.save(tmp_path / "copy")
    with zipfile.ZipFile(copy) as archive:
        assert json.loads(archive.read(METADATA_ENTRY))["observation_layout"] == LAYOUT.as_dict()
    _, obs = _observations(n_pairs=3)
    expected = policy.act(obs)
    for name, action in PPOPolicy.load(copy).act(obs).items():
        np.testing.assert_array_equal(action, expected[name])


def test_load_errors_name_the_path_and_the_sizes(tmp_path) -> None:
    missing = tmp_path / "nope.zip"
    with pytest.raises(FileNotFoundError, match=r"nope\.zip"):
        PPOPolicy.load(missing)
    garbage = tmp_path / "garbage.zip"
    garbage.write_text("not a zip")
    with pytest.raises(ValueError, match=r"garbage\.zip"):
        PPOPolicy.load(garbage)

    other, obs = _observations(n_neighbors=2)
    dim = len(obs["uav_0"])
    with pytest.raises(ValueError, match=rf"{dim}.*63|63.*{dim}"):
        PPOPolicy.load(SHIPPED_CHECKPOINT, env=other)
    with pytest.raises(ValueError, match=rf"{dim}.*63|63.*{dim}"):
        PPOPolicy.load(SHIPPED_CHECKPOINT).act(obs)


def test_stochastic_actions_are_seeded_by_reset() -> None:
    _, obs = _observations()
    policy = PPOPolicy.load(SHIPPED_CHECKPOINT, deterministic=False)
    policy.reset(7)
    first = policy.act(obs)
    policy.reset(7)
    for name, action in policy.act(obs).items():
        np.testing.assert_array_equal(action, first[name])


@pytest.mark.parametrize("model", ["dynamic", "kinematic"])
def test_the_shipped_policies_land_under_the_shield(model: str) -> None:
    # the acceptance figure (>= 80 % landed, no collision) on 4 of the README's 20 seeds
    env = CBFShield(aeroground_env.parallel_env(n_pairs=3, uav_model=model,
                                                landing_time=6.0, max_cycles=400))
    policy = PPOPolicy.load(SHIPPED_CHECKPOINTS[model], env=env)
    episodes = [run_episode(env, policy, seed=seed) for seed in range(4)]
    assert sum(m.landed for m in episodes) >= 10  # of 12 UAVs
    assert all(sum(m.collisions.values()) == 0 for m in episodes)


def test_the_shipped_checkpoints_are_small_and_carry_no_rollout_state() -> None:
    """A policy checkpoint leaves out SB3's last rollout (one observation row per training
    slot: 3.3 MB of the 3.9 of a run on 4 864 slots)."""
    for path in SHIPPED_CHECKPOINTS.values():
        assert path.stat().st_size < 1_000_000, path
        with zipfile.ZipFile(path) as archive:
            data = json.loads(archive.read("data"))
        assert "_last_obs" not in data and "_last_original_obs" not in data


def test_an_rllib_checkpoint_of_another_layout_is_refused(tmp_path) -> None:
    pytest.importorskip("ray")
    from agents.rllib_policy import CONFIG_FILE, LAYOUT_KEY, MODULE_IDS, MODULES_DIR, RLlibPolicy

    for kind in MODULE_IDS:
        (tmp_path / MODULES_DIR / kind).mkdir(parents=True)
    saved = LAYOUT.as_dict()
    saved["fields"]["docked"] = [30, 31]
    (tmp_path / CONFIG_FILE).write_text(json.dumps({"residual": None, LAYOUT_KEY: saved}))
    with pytest.raises(ValueError, match="'docked'"):
        RLlibPolicy.load(tmp_path)
