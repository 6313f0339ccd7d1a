"""The safety layer: barrier functions, the Watcher, batched CBF-QP filters, ``CBFShield`` and
its telemetry (``shields.telemetry``).

>>> import aeroground_env
>>> from shields import CBFShield, ShieldConfig
>>> env = CBFShield(aeroground_env.parallel_env(n_pairs=3), ShieldConfig(backend="fast"))
"""

from shields.config import BACKENDS, ShieldConfig
from shields.constraints import ConstraintSet, RowBlock
from shields.flat import FlatInfos
from shields.telemetry import FilterResult, ShieldSummary
from shields.watcher import Watcher
from shields.wrapper import CBFShield

__all__ = [
    "BACKENDS",
    "CBFShield",
    "ConstraintSet",
    "FilterResult",
    "FlatInfos",
    "RowBlock",
    "ShieldConfig",
    "ShieldSummary",
    "Watcher",
]
