"""The safety layer: barrier functions, the Watcher, batched CBF-QP filters, and the shielded
step (``shields.step``) with its two faces: ``CBFShield`` (PettingZoo, one copy) and
``vector_env`` / ``ShieldedVecEnv`` (SB3, B copies as one world; ``shields.vec``, imported on
first use: it needs stable-baselines3). What they report: ``shields.infos`` (the info dicts) and
``shields.telemetry`` (the arrays).

>>> import aeroground_env
>>> from shields import CBFShield, ShieldConfig
>>> env = CBFShield(aeroground_env.parallel_env(n_pairs=3), ShieldConfig(backend="fast"))
"""

from typing import TYPE_CHECKING, Any

from shields.config import BACKENDS, ShieldConfig
from shields.constraints import ConstraintSet, RowBlock
from shields.flat import FlatInfos
from shields.telemetry import FilterResult, ShieldReport, ShieldSummary
from shields.watcher import Watcher
from shields.wrapper import CBFShield

if TYPE_CHECKING:
    from shields.vec import ShieldedVecEnv, vector_env

__all__ = [
    "BACKENDS",
    "CBFShield",
    "ConstraintSet",
    "FilterResult",
    "FlatInfos",
    "RowBlock",
    "ShieldConfig",
    "ShieldReport",
    "ShieldSummary",
    "ShieldedVecEnv",
    "Watcher",
    "vector_env",
]


def __getattr__(name: str) -> Any:
    """``vector_env`` and ``ShieldedVecEnv`` on first use: they import stable-baselines3 (and
    torch), which ``import shields`` must not."""
    if name in ("vector_env", "ShieldedVecEnv"):
        from shields import vec

        return getattr(vec, name)
    raise AttributeError(f"module 'shields' has no attribute {name!r}")
