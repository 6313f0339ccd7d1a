"""The env's info dicts: plain ``dict`` s of Python values, built from one step's arrays.

Every agent of a step gets (``possible_agents`` order of the world's rows: UAVs 0..P-1, UGVs
P..2P-1, agent i belongs to pair ``i % P``):

| key            | value                                                                  |
|----------------|------------------------------------------------------------------------|
| collisions     | dict kind -> bodies overlapped this step (kinds AA, AG, GG, wall)       |
| cost           | float, the number of those overlaps (> 0 in collision)                  |
| clipped        | bool, the action was clipped to [-1, 1]                                 |
| tracking_error | float, m, distance of the controlled point from its setpoint           |
| landed         | bool, the agent's pair has docked                                       |
| landing_time   | float s when it docked, or None                                         |

They are ordinary dicts built when the step returns, so ``json.dumps``, orjson, dm-tree, torch's
pytree, SB3's ``VecMonitor(info_keywords=...)`` and TorchRL read them alike. A shield adds its
keys (:mod:`shields.telemetry`) at the detail level its config asks for; readers of many agents
take the step's arrays instead (``env.last_step``, the shield's ``last_report``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["ENV_INFO_KEYS", "EnvInfoArrays", "env_infos"]

Array = np.ndarray

ENV_INFO_KEYS: tuple[str, ...] = ("collisions", "cost", "clipped", "tracking_error", "landed",
                                  "landing_time")
"""The keys of every agent's info dict (:func:`env_infos`)."""


@dataclass(frozen=True)
class EnvInfoArrays:
    """The arrays behind one step's env infos, world numbering (2P agents, P pairs).

    counts (2P, 4) bodies overlapped per kind (:data:`aeroground_env.collisions.KINDS`),
    tracking_error (2P,) m, clipped (2P,) bool, landed (P,) bool, landed_at (P,) s (NaN:
    airborne). Hold arrays that later steps do not write into.
    """

    counts: Array
    tracking_error: Array
    clipped: Array
    landed: Array
    landed_at: Array


_NO_CONTACT: dict[str, int] = {"AA": 0, "AG": 0, "GG": 0, "wall": 0}
"""The collision counts of an agent that touched nothing (copied into each info dict)."""

_BLANK: dict[str, Any] = {"collisions": _NO_CONTACT, "cost": 0.0, "clipped": False,
                          "tracking_error": 0.0, "landed": False, "landing_time": None}
"""An info dict of an agent that touched nothing, was not clipped and has not landed (copied,
then its own values written; the keys in :data:`ENV_INFO_KEYS` order)."""


def env_infos(arrays: EnvInfoArrays, agents: Sequence[int] | Array) -> list[dict[str, Any]]:
    """The env's info dict of each of ``agents`` (K,) (world rows), built now: a new dict per
    agent (callers may write into them), values Python ``int``, ``float``, ``bool`` or None."""
    rows = np.asarray(agents, dtype=np.intp)
    pairs = rows % len(arrays.landed)
    # copies of one blank dict share its key table: a quarter faster than 2 000 literals; the
    # values most agents share stay the blank's, the others are written below
    blank, untouched = _BLANK.copy, _NO_CONTACT.copy
    infos = [blank() for _ in range(len(rows))]
    for info, error in zip(infos, arrays.tracking_error[rows].tolist(), strict=True):
        info["collisions"] = untouched()
        info["tracking_error"] = error
    for k in np.flatnonzero(arrays.clipped[rows]).tolist():
        infos[k]["clipped"] = True
    landed_at = arrays.landed_at[pairs]
    for k in np.flatnonzero(arrays.landed[pairs]).tolist():
        infos[k]["landed"] = True
    at = np.flatnonzero(~np.isnan(landed_at))
    for k, time in zip(at.tolist(), landed_at[at].tolist(), strict=True):
        infos[k]["landing_time"] = time
    counts = arrays.counts[rows]
    hit = np.flatnonzero(counts.any(axis=1))
    for k, (aa, ag, gg, wall) in zip(hit.tolist(), counts[hit].tolist(), strict=True):
        infos[k]["collisions"] = {"AA": aa, "AG": ag, "GG": gg, "wall": wall}
        infos[k]["cost"] = float(aa + ag + gg + wall)
    return infos
