"""The batched training world as a TorchRL env: :class:`TorchRLVecEnv`, batch size ``[B]``.

B copies of the training env (:class:`shields.vec.ShieldedVecEnv`: one array world, one
Watcher call and one QP call per agent kind per step) seen the way TorchRL's
``PettingZooWrapper(env, group_map=..., use_mask=True, done_on_any=False)`` sees one
:class:`shields.FlatInfos` env, for every copy at once. BenchMARL collects from it directly
(``aeroground train --engine benchmarl``; ``--vec-backend per_copy`` is the wrapper in a
``SerialEnv`` instead), so a step of B copies is one call, not B.

Layout (every entry has the batch dimension B first; n = N pairs per group)::

    (group, "observation")  (B, n, D) float32      group: "uav" or "ugv"
    (group, "action")       (B, n, 3) UAV, (B, n, 2) UGV, in [-1, 1]
    (group, "mask")         (B, n) bool: the agent is in ``env.agents`` (a docked UAV is not)
    (group, "reward" | "done" | "terminated" | "truncated")   (B, n, 1)
    (group, "info", key)    (B, n) float32, key in :data:`INFO_KEYS`
    "done" | "terminated" | "truncated"   (B, 1): every agent of the copy is done

Semantics, those of the wrapper (tests/train/test_torchrl_vec.py steps both side by side):
an agent that finished earlier in the episode has done, terminated and truncated True, zero
observation, reward and info entries; the copy is done when all its agents are. The info
entries are the :class:`~shields.FlatInfos` values of :data:`INFO_KEYS` (a subset of its
table: the ones built from the step's arrays, without per-agent dicts).

Resets: the world resets a copy as soon as its episode ends (the SB3 convention of the
batched env); this env reports the copy's last step and keeps the new episode's first
observation for the ``reset`` TorchRL's collectors call next on the done copies (``"_reset"``).
A full ``reset()`` resets every copy; a partial one of copies that are not done is refused
(the world cannot reset a single running copy). ``set_seed(s)``: copy i starts from ``s + i``
at the next full reset (as the engine's ``per_copy`` wrappers are seeded; TorchRL's own
``SerialEnv`` chain of seeds is another sequence).

Needs torchrl (the ``torchrl`` extra, or BenchMARL's own torchrl in ``.venv-benchmarl``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from aeroground_env.collisions import KINDS
from aeroground_env.infos import EnvInfoArrays
from shields.qp import Status
from shields.telemetry import ShieldReport
from shields.vec import ShieldedVecEnv
from train.ppo_config import TrainConfig
from train.training_env import landing_window

__all__ = ["GROUPS", "INFO_KEYS", "TorchRLVecEnv", "info_arrays", "training_torchrl_env"]

Array = np.ndarray

GROUPS: tuple[tuple[str, int], ...] = (("uav", 3), ("ugv", 2))
"""The TorchRL groups (one per agent kind, the agent id's prefix) and their action sizes."""
_STATUS = tuple((f"shield_status_{s.name.lower()}", s.value) for s in Status)
INFO_KEYS: tuple[str, ...] = (
    "cost", *(f"collisions_{k}" for k in KINDS), "clipped", "tracking_error", "landed",
    "landing_time", "shield_n_active", "shield_intervention", "shield_h_min",
    "shield_violations", "shield_status", *(key for key, _ in _STATUS),
)
"""Each group's ``info`` entries: :class:`shields.FlatInfos` keys of the same meaning."""


def info_arrays(arrays: EnvInfoArrays, report: ShieldReport) -> dict[str, Array]:
    """The :data:`INFO_KEYS` values of every agent (2P,), world numbering, from a step's (or a
    reset's) env info arrays and shield report, as :class:`shields.FlatInfos` computes them
    from the info dicts (``cost`` and ``clipped`` as :func:`shields.infos.extend_infos` extends
    them; NaN: no landing yet, no rows)."""
    counts, pairs = arrays.counts, np.arange(len(arrays.clipped)) % len(arrays.landed)
    violations = report.violations
    clipped = arrays.clipped if report.policy_clipped is None else (arrays.clipped
                                                                    | report.policy_clipped)
    status = report.result.status
    h_min = report.h_min
    out = {"cost": counts.sum(axis=1) + violations,
           **{f"collisions_{k}": counts[:, i] for i, k in enumerate(KINDS)},
           "clipped": clipped, "tracking_error": arrays.tracking_error,
           "landed": arrays.landed[pairs], "landing_time": arrays.landed_at[pairs],
           "shield_n_active": report.n_active_before,
           "shield_intervention": report.result.intervention,
           "shield_h_min": np.where(np.isfinite(h_min), h_min, np.nan),
           "shield_violations": violations, "shield_status": status,
           **{key: status == value for key, value in _STATUS}}
    return out


class TorchRLVecEnv(EnvBase):
    """TorchRL env of the copies of a :class:`~shields.vec.ShieldedVecEnv` (module docstring).

    Parameters
    ----------
    venv : the batched world, not yet reset (this env owns its resets and seeds).
    device : where the tensors go (the world steps on the CPU).
    """

    def __init__(self, venv: ShieldedVecEnv, device: Any = "cpu") -> None:
        b, n = venv.n_copies, venv.config.n_pairs
        super().__init__(device=device, batch_size=torch.Size([b]))
        self.venv = venv
        self.n_copies, self.n_pairs, self.slots_per_copy = b, n, venv.slots_per_copy
        self.group_map = {g: [f"{g}_{k}" for k in range(n)] for g, _ in GROUPS}
        p = venv.world.n_total
        rows = np.arange(b)[:, None] * n + np.arange(n)[None, :]  # (B, n) of each group
        self._slot_rows = np.concatenate([rows, rows + p], axis=1)  # (B, M) slot -> world row
        box = venv.observation_space
        obs_low = torch.as_tensor(np.broadcast_to(box.low, (b, n, *box.shape)).copy())
        obs_high = torch.as_tensor(np.broadcast_to(box.high, (b, n, *box.shape)).copy())
        group_shape = torch.Size([b, n])
        observation, action, reward, done = {}, {}, {}, {}
        for group, dim in GROUPS:
            infos = Composite({key: Unbounded(shape=group_shape, dtype=torch.float32)
                               for key in INFO_KEYS}, shape=group_shape)
            observation[group] = Composite(
                observation=Bounded(obs_low, obs_high, shape=(b, n, *box.shape),
                                    dtype=torch.float32),
                mask=Categorical(2, shape=group_shape, dtype=torch.bool), info=infos,
                shape=group_shape)
            action[group] = Composite(action=Bounded(-1.0, 1.0, shape=(b, n, dim),
                                                     dtype=torch.float32), shape=group_shape)
            reward[group] = Composite(reward=Unbounded(shape=(b, n, 1), dtype=torch.float32),
                                      shape=group_shape)
            done[group] = Composite({key: Categorical(2, shape=(b, n, 1), dtype=torch.bool)
                                     for key in ("done", "terminated", "truncated")},
                                    shape=group_shape)
        root = {key: Categorical(2, shape=(b, 1), dtype=torch.bool)
                for key in ("done", "terminated", "truncated")}
        self.observation_spec = Composite(observation, shape=(b,))
        self.action_spec = Composite(action, shape=(b,))
        self.reward_spec = Composite(reward, shape=(b,))
        self.done_spec = Composite({**root, **done}, shape=(b,))
        self._now: dict[str, Any] | None = None  # the current state's entries, per group
        self._pending = np.zeros(b, dtype=bool)  # copies reset by the world, not yet reported
        self._everyone = np.ones(2 * p, dtype=bool)

    # ---------------------------------------------------------------------------------------------
    def _set_seed(self, seed: int | None) -> None:
        self.venv.seed(seed)  # the next full reset: copy i from seed + i

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:
        reset = None if tensordict is None else tensordict.get("_reset", None)
        if reset is not None and self._now is not None:
            want = reset.reshape(self.n_copies).cpu().numpy()
            if self._pending[want].all():  # copies the world already reset: report them
                self._pending[want] = False
                return self._entries(self._now, None)
            if not want.all():
                running = np.flatnonzero(want & ~self._pending).tolist()
                raise ValueError(f"copies {running} are not done: the batched world resets a "
                                 "running copy only with all the others (reset() without "
                                 "'_reset')")
        obs = self.venv.reset()
        self._now = self._state(obs, self.venv.reset_arrays, self._everyone)
        self._pending[:] = False
        return self._entries(self._now, None)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        b, m, n = self.n_copies, self.slots_per_copy, self.n_pairs
        acts = np.zeros((b, m, 3), dtype=np.float32)
        for (group, dim), part in zip(GROUPS, (slice(0, n), slice(n, m)), strict=True):
            acts[:, part, :dim] = tensordict.get((group, "action")).detach().cpu().numpy()
        obs, rewards, _, infos = self.venv.step(acts.reshape(b * m, 3))
        outcome = self.venv.last_outcome
        assert outcome is not None and self.venv.last_report is not None
        ended = np.flatnonzero(outcome.ended)
        last_obs = obs.copy()
        for c in ended.tolist():  # their last step, the new episode's first obs kept
            for slot in range(c * m, (c + 1) * m):
                last_obs[slot] = infos[slot]["terminal_observation"]
        live = outcome.acting
        done = ~live | outcome.terminated | outcome.truncated
        step = self._state(last_obs, outcome.arrays, ~done, self.venv.last_report)
        dead = ~live[self._slot_rows]
        for values in step["info"].values():  # as the wrapper: zeros but for those that acted
            values[dead] = 0.0
        step["reward"] = rewards.reshape(b, m)
        out = self._entries(step, {"done": done, "terminated": ~live | outcome.terminated,
                                   "truncated": ~live | outcome.truncated})
        if len(ended):  # the state the next reset reports for them
            fresh = self._state(obs, self.venv.reset_arrays, self._everyone)
            for key in ("obs", "mask"):
                step[key][ended] = fresh[key][ended]
            for key, values in fresh["info"].items():
                step["info"][key][ended] = values[ended]
            self._pending[ended] = True
        self._now = step
        return out

    # ---------------------------------------------------------------------------------------------
    def _state(self, slot_obs: Array, arrays: EnvInfoArrays | None, mask: Array,
               report: ShieldReport | None = None) -> dict[str, Any]:
        """Per-copy arrays (B, M, ...) of a state, slot order: obs from the slots' observations
        (B * M, D), mask from ``mask`` (2P,) and the infos from the arrays and the report
        (world numbering; None: the shield's report of a reset, the current selection's)."""
        b, m, rows = self.n_copies, self.slots_per_copy, self._slot_rows
        assert arrays is not None
        if report is None:
            report = self.venv.shield.idle_report()
        values = info_arrays(arrays, report)
        return {"obs": slot_obs.reshape(b, m, -1), "mask": mask[rows],
                "info": {key: np.asarray(v, dtype=np.float32)[rows] for key, v in values.items()}}

    def _entries(self, state: dict[str, Any], flags: dict[str, Array] | None) -> TensorDict:
        """The TensorDict of ``state`` (copies of its arrays) with the step's ``flags`` (2P,)
        world numbering (None: a reset's, all False, and no reward)."""
        b, m, n = self.n_copies, self.slots_per_copy, self.n_pairs
        no = np.zeros((b, m), dtype=bool)
        ends = {key: no if flags is None else flags[key][self._slot_rows]
                for key in ("done", "terminated", "truncated")}
        out: dict[str, Any] = {key: torch.tensor(value.all(axis=1)[:, None])
                               for key, value in ends.items()}
        for (group, _), part in zip(GROUPS, (slice(0, n), slice(n, m)), strict=True):
            entry: dict[str, Any] = {
                "observation": torch.tensor(state["obs"][:, part]),
                "mask": torch.tensor(state["mask"][:, part]),
                "info": TensorDict({k: torch.tensor(v[:, part]) for k, v in state["info"].items()},
                                   batch_size=[b, n]),
                **{key: torch.tensor(value[:, part, None]) for key, value in ends.items()},
            }
            if flags is not None:
                entry["reward"] = torch.tensor(state["reward"][:, part, None])
            out[group] = TensorDict(entry, batch_size=[b, n])
        return TensorDict(out, batch_size=[b], device=self.device)


def training_torchrl_env(config: TrainConfig, num_envs: int, seed: int | None = None,
                         device: Any = "cpu") -> TorchRLVecEnv:
    """``num_envs`` copies of the training env of ``config``
    (:func:`train.training_env.make_env`'s: the shield, rewards and signal-time draws) as one
    :class:`TorchRLVecEnv`; copy i starts from ``seed + i``. Needs an ideal shield link (the
    batched world's)."""
    venv = ShieldedVecEnv(config.env_config(), num_envs, config.shield_config(), seed=seed,
                          landing_window=landing_window(config))
    return TorchRLVecEnv(venv, device=device)
