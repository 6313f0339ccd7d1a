"""The batched training world as a TorchRL env (train.torchrl_vec): TorchRL's spec check, and
step for step the same as a SerialEnv of TorchRL's PettingZooWrapper on FlatInfos copies
(BenchMARL's ``per_copy`` backend), through docked UAVs, episode ends and auto-resets. Runs
with the torchrl extra and in .venv-benchmarl (BenchMARL's torchrl)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("torchrl")

from tensordict import TensorDictBase  # noqa: E402
from torchrl.envs import SerialEnv  # noqa: E402
from torchrl.envs.libs.pettingzoo import PettingZooWrapper  # noqa: E402
from torchrl.envs.utils import check_env_specs  # noqa: E402

import aeroground_env  # noqa: E402
from agents import NominalPolicy  # noqa: E402
from shields import FlatInfos  # noqa: E402
from train.ppo_config import TrainConfig  # noqa: E402
from train.torchrl_vec import GROUPS, INFO_KEYS, training_torchrl_env  # noqa: E402
from train.training_env import make_env  # noqa: E402

pytestmark = pytest.mark.filterwarnings("ignore:PettingZoo in TorchRL is tested:UserWarning")

# short episodes, an early signal, a jittered one: copies end at different steps, UAVs dock
CONFIG = TrainConfig(pairs=2, max_cycles=70, landing_time=0.6, landing_time_jitter=0.4)


def _wrapper() -> PettingZooWrapper:
    env = FlatInfos(make_env(CONFIG, infos="full"))
    names = env.possible_agents
    group_map = {g: [a for a in names if a.startswith(g + "_")] for g, _ in GROUPS}
    return PettingZooWrapper(env=env, group_map=group_map, use_mask=True, done_on_any=False)


def _actions(n: int) -> Callable[[TensorDictBase, int], None]:
    """The nominal controller for 45 steps of every 50 (the UAVs dock), random actions in
    between (clipped ones included)."""
    nominal = NominalPolicy(aeroground_env.parallel_env(n_pairs=n))
    rng = np.random.default_rng(0)

    def act(td: TensorDictBase, t: int) -> None:
        for group, dim in GROUPS:
            obs = td[group, "observation"]
            if t % 50 < 45:
                a = nominal.act_matrix(obs.reshape(-1, obs.shape[-1]).numpy())[:, :dim]
            else:
                a = rng.uniform(-1.3, 1.3, (obs.shape[0] * obs.shape[1], dim))
            td[group, "action"] = torch.as_tensor(a, dtype=torch.float32).reshape(
                *obs.shape[:-1], dim)

    return act


def _assert_same(ours: TensorDictBase, theirs: TensorDictBase, where: str) -> None:
    assert set(ours.keys(True, True)) <= set(theirs.keys(True, True)), where
    for key in ours.keys(True, True):
        x, y = ours.get(key), theirs.get(key)
        if x.dtype == torch.bool:
            assert torch.equal(x, y), (where, key)
        else:  # float32 both; NaN (no landing yet, no rows) on both sides
            torch.testing.assert_close(x, y, rtol=0, atol=1e-6, equal_nan=True,
                                       msg=f"{where} {key}")


def test_specs() -> None:
    env = training_torchrl_env(CONFIG, 3, seed=0)
    check_env_specs(env, seed=0)
    assert env.batch_size == (3,)
    assert env.group_map == {"uav": ["uav_0", "uav_1"], "ugv": ["ugv_0", "ugv_1"]}
    for group, dim in GROUPS:
        assert env.full_action_spec[group, "action"].shape == (3, 2, dim)
        assert set(env.full_observation_spec[group, "info"].keys()) == set(INFO_KEYS)


def test_steps_like_a_serial_env_of_pettingzoo_wrappers() -> None:
    b = 3
    ours = training_torchrl_env(CONFIG, b, seed=4)
    theirs = SerialEnv(b, _wrapper)
    act = _actions(CONFIG.pairs)
    td = ours.reset()
    ref = theirs.reset(list_of_kwargs=[{"seed": 4 + i} for i in range(b)])
    _assert_same(td, ref, "reset")
    ends = docked_running = 0
    for t in range(200):
        act(td, t)
        for group, _ in GROUPS:
            ref[group, "action"] = td[group, "action"].clone()
        step, td = ours.step_and_maybe_reset(td)
        ref_step, ref = theirs.step_and_maybe_reset(ref)
        _assert_same(step["next"], ref_step["next"], f"step {t}")
        _assert_same(td, ref, f"after step {t}")
        done = step["next", "done"].squeeze(-1)
        ends += int(done.sum())
        docked = ~step["next", "uav", "mask"]
        docked_running += int(docked[~done].sum())
    assert ends >= 6 and docked_running > 0  # auto-resets and UAVs docked mid-episode


def test_a_partial_reset_of_running_copies_is_refused() -> None:
    env = training_torchrl_env(CONFIG, 2, seed=0)
    td = env.reset()
    td["_reset"] = torch.tensor([[True], [False]])
    with pytest.raises(ValueError, match=r"copies \[0\] are not done"):
        env.reset(td)
    again = env.reset()  # a full reset is always possible
    assert not again["done"].any()


def test_set_seed_seeds_the_next_full_reset() -> None:
    a, b = training_torchrl_env(CONFIG, 2), training_torchrl_env(CONFIG, 2)
    a.set_seed(11)
    b.set_seed(11)
    first = a.reset()["uav", "observation"]
    assert torch.equal(first, b.reset()["uav", "observation"])
    assert not torch.equal(first[0], first[1])  # copy i starts from seed + i
    c = training_torchrl_env(CONFIG, 2, seed=11)
    assert torch.equal(first, c.reset()["uav", "observation"])
