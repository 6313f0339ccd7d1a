"""The Watcher as an edge service: the versioned messages (:mod:`shields.edge.schema`) and
the Zenoh transport (:mod:`shields.edge.transport`): ``CBFShield(env, config,
edge=EdgeConfig(...))`` takes the filters' data from a Watcher process started by
:func:`spawn_watcher` (or ``aeroground edge watcher``). Requires ``aeroground[edge]``."""

from shields.edge.schema import SCHEMA_VERSION
from shields.edge.transport import (
    CLOCKS,
    EdgeClient,
    EdgeConfig,
    EdgeFaults,
    EdgeStats,
    serve,
    spawn_watcher,
)

__all__ = ["CLOCKS", "SCHEMA_VERSION", "EdgeClient", "EdgeConfig", "EdgeFaults", "EdgeStats",
           "serve", "spawn_watcher"]
