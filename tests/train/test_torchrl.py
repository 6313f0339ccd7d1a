"""TorchRL's PettingZooWrapper on FlatInfos: specs, rollouts, agents that leave (docked UAVs)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("torchrl")

from tensordict import TensorDictBase  # noqa: E402
from torchrl.envs.libs.pettingzoo import PettingZooWrapper  # noqa: E402
from torchrl.envs.utils import check_env_specs  # noqa: E402

import aeroground_env  # noqa: E402
from agents import NominalPolicy  # noqa: E402
from agents.base import MatrixPolicy  # noqa: E402
from shields import CBFShield, FlatInfos, ShieldConfig  # noqa: E402

pytestmark = pytest.mark.filterwarnings("ignore:PettingZoo in TorchRL is tested:UserWarning")
GROUPS = (("uav", 3), ("ugv", 2))  # group name, action dim


def _flat_env(n: int, shielded: bool = True, **overrides: Any) -> FlatInfos:
    env: Any = aeroground_env.parallel_env(n_pairs=n, uav_model="kinematic", **overrides)
    if shielded:
        env = CBFShield(env, ShieldConfig(backend="fast"))
    return FlatInfos(env)


def _torchrl(env: FlatInfos, **kwargs: Any) -> PettingZooWrapper:
    """One TorchRL group per agent kind; a mask since docked UAVs leave ``env.agents``;
    ``done_on_any=False`` so that the episode goes on when one of them leaves."""
    names = env.possible_agents
    group_map = {group: [a for a in names if a.startswith(group)] for group, _ in GROUPS}
    kwargs = {"use_mask": True, "done_on_any": False, **kwargs}
    return PettingZooWrapper(env=env, group_map=group_map, seed=0, **kwargs)


def _td_policy(policy: MatrixPolicy) -> Callable[[TensorDictBase], TensorDictBase]:
    """A TorchRL policy (tensordict in, actions written) from one of the project's policies."""

    def act(td: TensorDictBase) -> TensorDictBase:
        for group, dim in GROUPS:
            actions = policy.act_matrix(td[group, "observation"].numpy())[:, :dim]
            td[group, "action"] = torch.as_tensor(actions, dtype=torch.float32)
        return td

    return act


@pytest.mark.parametrize("shielded", [True, False], ids=["shielded", "plain"])
def test_check_env_specs(shielded: bool) -> None:
    env = _torchrl(_flat_env(3, shielded, max_cycles=50))
    check_env_specs(env, seed=0)
    keys = set(env.observation_spec["uav", "info"].keys())
    assert ("shield_intervention" in keys) == shielded and "collisions_AA" in keys


def test_random_rollout_carries_the_intervention() -> None:
    """200 random steps, N=4, one time limit (reset) on the way: the shield's figure is in the
    tensordict for both kinds, finite, and positive where the shield corrected an action."""
    torch.manual_seed(0)
    env = _torchrl(_flat_env(4, max_cycles=120))
    td = env.rollout(200, break_when_any_done=False)
    assert td.batch_size == (200,)
    assert td["next", "done"].squeeze(-1).nonzero().flatten().tolist() == [119]
    assert td["next", "truncated"][119].all()
    shares = []
    for group, _ in GROUPS:
        intervention = td["next", group, "info", "shield_intervention"]
        assert intervention.shape == (200, 4)
        assert torch.isfinite(intervention).all()
        shares.append((intervention > 1e-6).float().mean().item())
    assert max(shares) > 0, shares
    assert torch.isnan(td["next", "uav", "info", "landing_time"]).all()  # None: no UAV docked


def test_docked_uavs_are_masked_and_the_episode_goes_on() -> None:
    """The nominal controller docks every UAV: each leaves ``env.agents`` (mask False, done
    True from then on) while the others go on; the episode ends when the UGVs stop."""
    n = 4
    env = _torchrl(_flat_env(n, landing_time=0.5, max_cycles=300))
    td = env.rollout(100, policy=_td_policy(NominalPolicy(env)), break_when_any_done=True)
    mask, done = td["next", "uav", "mask"], td["next", "uav", "done"].squeeze(-1)
    last = len(td) - 1
    assert td["next", "done"][last].item() and not td["next", "done"][:last].any()
    assert td["next", "ugv", "terminated"][last].all()  # stop_when_landed
    first = int((~mask).any(dim=1).nonzero()[0])
    assert first < last and (~mask[first]).sum() < n  # one left, the others fly on
    assert not td["next", "done"][first]
    assert not mask[last].any() and done[last].all()
    for i in range(n):
        docked = int((~mask[:, i]).nonzero()[0])
        assert done[docked:, i].all() and not done[:docked, i].any()
        assert td["uav", "mask"][docked, i]  # it acted on its docking step: use the root mask
        assert td["next", "uav", "truncated"][docked + 1:, i].all()  # TorchRL: gone = both
        times = td["next", "uav", "info", "landing_time"][:, i]
        assert torch.isfinite(times[docked]) and torch.isnan(times[:docked]).all()
    # TorchRL's default for parallel envs (done_on_any=True) ends the episode at the first dock
    env_any = _torchrl(_flat_env(n, landing_time=0.5, max_cycles=300), done_on_any=True)
    td_any = env_any.rollout(100, policy=_td_policy(NominalPolicy(env)))
    assert len(td_any) == first + 1
    # and without the mask the step after the first dock is refused
    env_no_mask = _torchrl(_flat_env(n, landing_time=0.5, max_cycles=300), use_mask=False)
    with pytest.raises(ValueError, match="use_mask=True"):
        env_no_mask.rollout(100, policy=_td_policy(NominalPolicy(env)))


def test_the_documented_recipe_runs(capsys: pytest.CaptureFixture[str]) -> None:
    """The TorchRL snippet of docs/clients.md (pasted into the README) runs as written."""
    text = (Path(__file__).parents[2] / "docs" / "clients.md").read_text()
    snippet = text.split("```python\n", 1)[1].split("```", 1)[0]
    exec(compile(snippet, "docs/clients.md", "exec"), {})
    assert "mean intervention" in capsys.readouterr().out
