"""``FlatInfos``: the env with flat, fixed-key, numeric infos (TorchRL, RLlib metrics, loggers).

The default infos are nested (``infos[agent]["collisions"]["AA"]``,
``infos[agent]["shield"]["active"]["AGO"]``) and hold ``None``, strings and arrays: readable, but
clients that turn every info value into a tensor (TorchRL's ``PettingZooWrapper``: "Could not infer
dtype of dict") or a metric (RLlib, TensorBoard) cannot take them. ``FlatInfos(env)`` is an opt-in
PettingZoo parallel wrapper that rewrites them, every step and at reset, as one flat dict per agent:

- keys are fixed per agent kind and per wrapped env: every UAV gets the same keys on every step,
  reset included, and so does every UGV (:meth:`FlatInfos.info_keys` lists them before a reset);
- values are Python ``int`` (counts, codes, 0/1 flags) or ``float``; a value the nested infos give
  as ``None`` (no landing yet, no barrier rows) is ``nan``; nothing else is ever ``nan``;
- vectors are split into components, fixed length per kind: UAV commands ``_x, _y, _z`` (world
  velocity, m/s), UGV commands ``_x, _y`` (velocity of the NID offset point, m/s);
- the shield's ``status`` string is an int code (``shields.qp.Status``: 0 optimal, 1 relaxed,
  2 fallback) plus one 0/1 key per status, whose sum or mean over agents counts or rates them;
- the ``shield_*`` keys exist only when a :class:`~shields.wrapper.CBFShield` is in the wrapped
  chain; on the plain env they are absent (not NaN-filled), so the key set is that of the env.

Keys (``[,z]``: UAVs only; ``collisions_*`` follow :data:`aeroground_env.collisions.KINDS`):

| key                                      | type  | meaning                                       |
|------------------------------------------|-------|-----------------------------------------------|
| cost                                     | float | overlaps (+ shield violations): > 0 unsafe    |
| collisions_{AA,AG,GG,wall}               | int   | bodies of each kind overlapped this step      |
| clipped                                  | int   | 1: the action was clipped to [-1, 1]          |
| tracking_error                           | float | distance to the setpoint, m                   |
| landed                                   | int   | 1: the pair's UAV has docked                  |
| landing_time                             | float | when the pair's UAV docked, s (nan: not yet)  |
| shield_n_active                          | int   | constraint rows of the agent's QP             |
| shield_active_{AA,AGO,AGC,GG,box}        | int   | those rows per barrier family                 |
| shield_n_full                            | int   | unpruned rows: 2N + 4 (UAV), N + 3 (UGV)      |
| shield_overflow                          | int   | proximal rows dropped for capacity            |
| shield_binding                           | int   | rows binding at the solution                  |
| shield_intervention                      | float | abs(u_safe - u_nominal), m/s                  |
| shield_h_min                             | float | smallest barrier value after step (nan: none) |
| shield_violations                        | int   | rows with h < 0 after the step                |
| shield_status                            | int   | 0 optimal, 1 relaxed, 2 fallback              |
| shield_status_{optimal,relaxed,fallback} | int   | 1 for the step's status, else 0               |
| shield_slack                             | float | the relaxed problem's slack (0 otherwise)     |
| shield_age                               | int   | age of the constraint data used, steps        |
| shield_watchdog                          | int   | 1: data too old, safe behaviour filtered      |
| shield_speed_cap                         | float | speed cap (capacity, platform), m/s (nan: no) |
| shield_u_nominal_{x,y[,z]}               | float | the policy's velocity command, m/s            |
| shield_u_safe_{x,y[,z]}                  | float | the filter's velocity, m/s                    |

Keys of the nested infos not in this table (added by other wrappers) are not carried over.

TorchRL (see ``docs/clients.md``): group the agents by kind, ``use_mask=True`` since docked UAVs
leave ``env.agents``, and read ``td["next", "uav", "info", "shield_intervention"]``:

>>> import aeroground_env
>>> from shields import CBFShield, FlatInfos
>>> env = FlatInfos(CBFShield(aeroground_env.parallel_env(n_pairs=3)))
>>> _, infos = env.reset(seed=0)
>>> infos["uav_0"]["shield_intervention"], infos["uav_0"]["landing_time"]
(0.0, nan)
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from operator import itemgetter
from typing import Any

import gymnasium
import numpy as np
from pettingzoo import ParallelEnv

from aeroground_env.collisions import KINDS
from aeroground_env.env import AeroGroundEnv
from shields.qp import Status
from shields.telemetry import FAMILIES, STATUS_NAMES
from shields.wrapper import AeroGroundWrapper, CBFShield

Array = np.ndarray
Info = dict[str, Any]
FlatInfo = dict[str, float | int]

_NAN = math.nan
_UAV_AXES, _UGV_AXES = ("x", "y", "z"), ("x", "y")
ENV_KEYS: tuple[str, ...] = (
    "cost", *(f"collisions_{k}" for k in KINDS), "clipped", "tracking_error", "landed",
    "landing_time",
)
"""Flat keys every agent has, in order."""
_STATUS_ORDER = tuple(STATUS_NAMES[Status(k)] for k in range(len(Status)))
SHIELD_SCALAR_KEYS: tuple[str, ...] = (
    "shield_n_active", *(f"shield_active_{f}" for f in FAMILIES), "shield_n_full",
    "shield_overflow", "shield_binding", "shield_intervention", "shield_h_min",
    "shield_violations", "shield_status", *(f"shield_status_{s}" for s in _STATUS_ORDER),
    "shield_slack", "shield_age", "shield_watchdog", "shield_speed_cap",
)
"""Flat ``shield_*`` keys every agent of a shielded env has before its velocity components."""
# status label -> (code, one 0/1 flag per status), built once
_STATUS_ROW: dict[str, tuple[int, ...]] = {
    label: (code, *(int(code == k) for k in range(len(Status))))
    for code, label in enumerate(_STATUS_ORDER)
}
_collisions = itemgetter(*KINDS)
_families = itemgetter(*FAMILIES)


def flat_keys(is_uav: bool, shielded: bool) -> tuple[str, ...]:
    """The flat info keys of one agent kind, in order (UAV vectors 3 components, UGV 2)."""
    if not shielded:
        return ENV_KEYS
    axes = _UAV_AXES if is_uav else _UGV_AXES
    vectors = tuple(f"shield_{v}_{a}" for v in ("u_nominal", "u_safe") for a in axes)
    return ENV_KEYS + SHIELD_SCALAR_KEYS + vectors


def _env_values(info: Info) -> list[float | int]:
    """The values of :data:`ENV_KEYS` from one nested info dict."""
    landing_time = info["landing_time"]
    return [
        float(info["cost"]), *_collisions(info["collisions"]), int(info["clipped"]),
        float(info["tracking_error"]), int(info["landed"]),
        _NAN if landing_time is None else float(landing_time),
    ]


def _shield_values(shield: Info) -> list[float | int]:
    """The values of the ``shield_*`` keys from one ``info["shield"]`` dict (vectors last)."""
    h_min = shield["h_min"]
    return [
        shield["n_active"], *_families(shield["active"]), shield["n_full"], shield["overflow"],
        shield["binding"], float(shield["intervention"]), _NAN if h_min is None else float(h_min),
        shield["violations"], *_STATUS_ROW[shield["status"]], float(shield["slack"]),
        shield["age"], int(shield["watchdog"]),
        _NAN if shield["speed_cap"] is None else float(shield["speed_cap"]),
        *np.asarray(shield["u_nominal"], dtype=float).tolist(),
        *np.asarray(shield["u_safe"], dtype=float).tolist(),
    ]


def _chain(env: Any) -> list[Any]:
    """The wrappers from ``env`` down to the base env (read from ``env.env``, no __getattr__)."""
    chain = []
    while env is not None:
        chain.append(env)
        env = vars(env).get("env")
    return chain


class FlatInfos(AeroGroundWrapper):
    """An AeroGround parallel env (plain or shielded) with flat, fixed-key, numeric infos.

    Observations, actions, rewards and done flags pass through unchanged; only the info dicts are
    rewritten (see the module docstring for the key table).

    Parameters
    ----------
    env : an AeroGround parallel env or a wrapper of one (e.g. :class:`~shields.CBFShield`).
    """

    def __init__(self, env: ParallelEnv) -> None:
        super().__init__(env)
        chain = _chain(env)
        base = chain[-1]
        if not isinstance(base, AeroGroundEnv):
            raise TypeError(f"FlatInfos needs an AeroGround env, got {type(base).__name__}")
        if any(isinstance(e, FlatInfos) for e in chain):
            raise TypeError("the env already has flat infos (FlatInfos is applied twice)")
        self._base: AeroGroundEnv = base
        shields = [e for e in chain if isinstance(e, CBFShield)]
        self.shielded = bool(shields)
        """Whether the ``shield_*`` keys are present (a CBFShield is in the chain)."""
        if shields and shields[0].config.infos != "full":
            raise ValueError(f"FlatInfos flattens the shield's full table: the CBFShield has "
                             f"ShieldConfig.infos={shields[0].config.infos!r}, needs 'full'")
        n = base.config.n_pairs
        self._keys: dict[str, tuple[str, ...]] = {
            name: flat_keys(i < n, self.shielded) for i, name in enumerate(base.possible_agents)
        }
        self._flatten: Callable[[Info], list[float | int]] = (
            self._flat_shielded if self.shielded else _env_values
        )

    # explicit forwards (no reliance on the wrapper's __getattr__)
    @property
    def metadata(self) -> dict[str, Any]:  # type: ignore[override]
        return self._base.metadata

    @property
    def state_space(self) -> gymnasium.spaces.Box:
        return self._base.state_space

    @property
    def render_mode(self) -> str | None:  # type: ignore[override]
        return self._base.render_mode

    def info_keys(self, agent: str) -> tuple[str, ...]:
        """The fixed flat info keys of ``agent`` (the same for every agent of its kind)."""
        return self._keys[agent]

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Array], dict[str, FlatInfo]]:
        obs, infos = self.env.reset(seed=seed, options=options)
        if self.shielded and any("shield" not in info for info in infos.values()):
            raise ValueError("a CBFShield is in the chain but the infos have no 'shield' entry")
        return obs, self._flat(infos)

    def step(
        self, actions: Mapping[str, Any]
    ) -> tuple[
        dict[str, Array], dict[str, float], dict[str, bool], dict[str, bool], dict[str, FlatInfo]
    ]:
        obs, rewards, terminated, truncated, infos = self.env.step(actions)
        return obs, rewards, terminated, truncated, self._flat(infos)

    def flatten(self, agent: str, info: Info) -> FlatInfo:
        """One agent's nested info dict -> its flat dict (keys :meth:`info_keys`)."""
        return self._flat({agent: info})[agent]

    # ---------------------------------------------------------------------------------------------
    def _flat(self, infos: Mapping[str, Info]) -> dict[str, FlatInfo]:
        keys, flatten = self._keys, self._flatten
        return {name: dict(zip(keys[name], flatten(info), strict=True))
                for name, info in infos.items()}

    @staticmethod
    def _flat_shielded(info: Info) -> list[float | int]:
        return [*_env_values(info), *_shield_values(info["shield"])]
