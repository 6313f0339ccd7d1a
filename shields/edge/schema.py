"""The edge messages, version 1: poses up (localization system -> Watcher), constraint data
down (Watcher -> each agent's filter), one Zenoh key per agent and direction (the paper's star:
2N links each way). Little-endian, fixed layouts (NumPy structured dtypes); every message
starts with the same 8 bytes, so a reader can refuse what it does not understand.

Keys (``<run>`` names one session, so that several can share a Zenoh network):

| key                           | from -> to                  | payload, bytes        |
|-------------------------------|-----------------------------|-----------------------|
| ``aeroground/<run>/pose/<i>`` | localization -> Watcher     | POSE: 120             |
| ``aeroground/<run>/data/<i>`` | Watcher -> agent i's filter | DATA_HEAD + s SLOT: 48 + 80 s |

``i`` is the agent's row in ``possible_agents`` (UAVs 0..N-1, UGVs N..2N-1).

Common header: ``magic`` b"AGRD", ``version`` (:data:`SCHEMA_VERSION`), ``kind`` (1 pose, 2
data), ``flags``.

Pose (one agent at env step ``step`` of episode ``episode``, sim time ``t``; ``flags`` bit 0:
its pair has docked, bit 1: the landing signal was given): ``state`` (10,) float64, a UAV's
position (3), velocity (3) and attitude (3) then 0; a UGV's pose x, y, theta (3), centre
velocity (2), yaw rate, offset point (2) and its velocity (2). ``n_pairs`` N.

Data (agent ``agent``'s row of :class:`shields.constraints.ConstraintData`): ``episode`` and
``stamp`` (the env step) of the snapshot it was computed on (an agent keeps the newest of its
episode: older, repeated or reordered messages are discarded), ``count`` the slots that become
QP rows, ``slots`` the slots sent (after ``count``: a late link's yield rows), ``overflow``,
``limit``, ``speed_cap`` (inf: none), ``watcher_us`` the Watcher's CPU time for the whole
snapshot (us); then ``slots`` :data:`SLOT` records: the barrier ``kind``
(:data:`shields.constraints.KIND_NAMES`), ``shared``, the ``other`` agent, its ``point`` and
``vel`` at the snapshot and the pair's ``escape`` speeds.

Floats are sent as float64, bit for bit: the filter's rows from a message equal the in-process
Watcher's (``tests/shields/test_edge.py``).
"""

from __future__ import annotations

import struct
from collections.abc import Sequence

import numpy as np

from aeroground_env.state import WorldState
from shields.constraints import PAD, ConstraintData

__all__ = ["DATA_HEAD", "POSE", "SCHEMA_VERSION", "SLOT", "data_header", "decode_data",
           "decode_poses", "encode_data", "encode_poses", "keys", "pose_header"]

Array = np.ndarray

SCHEMA_VERSION = 1
MAGIC = b"AGRD"
KIND_POSE, KIND_DATA = 1, 2
_HEAD = [("magic", "S4"), ("version", "<u2"), ("kind", "u1"), ("flags", "u1")]

POSE = np.dtype([*_HEAD, ("agent", "<u4"), ("n_pairs", "<u4"), ("episode", "<u4"),
                         ("pad", "<u4"), ("step", "<i8"), ("t", "<f8"),
                         ("state", "<f8", (10,))])
"""One agent's pose message (120 bytes)."""
DATA_HEAD = np.dtype([*_HEAD, ("agent", "<u4"), ("slots", "<u2"), ("count", "<u2"),
                              ("episode", "<u4"), ("overflow", "<u4"), ("limit", "<u4"),
                              ("watcher_us", "<u4"), ("stamp", "<i8"), ("speed_cap", "<f8")])
"""The fixed part of one agent's data message (48 bytes)."""
SLOT = np.dtype([("kind", "i1"), ("shared", "u1"), ("pad", "<u2"), ("other", "<i4"),
                 ("point", "<f8", (3,)), ("vel", "<f8", (3,)), ("escape", "<f8", (3,))])
"""One slot of a data message (80 bytes)."""

LANDED, SIGNAL = 1, 2


def keys(run: str) -> dict[str, str]:
    """The key expressions of session ``run``: ``pose`` and ``data`` prefixes (append the
    agent's row) and their wildcards ``poses`` / ``datas``."""
    if not run or any(c in run for c in "/*$?# "):
        raise ValueError(f"EdgeConfig.run must be a non-empty key chunk (no / * $ ? # or "
                         f"spaces), got {run!r}")
    base = f"aeroground/{run}"
    return {"pose": f"{base}/pose/", "data": f"{base}/data/", "poses": f"{base}/pose/*",
            "datas": f"{base}/data/*"}


def _check(head: np.void | Array, kind: int, what: str) -> None:
    _check_head(bytes(head["magic"]), int(head["version"]), int(head["kind"]), kind, what)


def encode_poses(state: WorldState, episode: int) -> list[bytes]:
    """Every agent's pose message (2N,) at ``state`` (one world, not a batched view)."""
    n = state.n_pairs
    rec = np.zeros(2 * n, dtype=POSE)
    rec["magic"], rec["version"], rec["kind"] = MAGIC, SCHEMA_VERSION, KIND_POSE
    rec["agent"], rec["episode"] = np.arange(2 * n), episode
    rec["n_pairs"], rec["step"], rec["t"] = n, state.step, state.t
    landed = np.concatenate([state.landed, state.landed]).astype(np.uint8)
    rec["flags"] = landed * LANDED + (SIGNAL if state.landing_signal else 0)
    uav, ugv = rec["state"][:n], rec["state"][n:]
    uav[:, 0:3], uav[:, 3:6], uav[:, 6:9] = state.uav_pos, state.uav_vel, state.uav_att
    ugv[:, 0:3], ugv[:, 3:5], ugv[:, 5] = state.ugv_pose, state.ugv_vel, state.ugv_omega
    ugv[:, 6:8], ugv[:, 8:10] = state.ugv_offset_pos, state.ugv_offset_vel
    raw = rec.tobytes()
    size = POSE.itemsize
    return [raw[k * size:(k + 1) * size] for k in range(2 * n)]


def decode_poses(messages: Sequence[bytes], platform_height: float) -> WorldState:
    """The snapshot of 2N pose messages, one per agent (any order; their steps may differ: the
    snapshot's ``step`` and ``t`` are the oldest one's, what the data's age is counted from)."""
    rec = np.frombuffer(b"".join(messages), dtype=POSE)
    if len(rec) == 0:
        raise ValueError("no pose messages")
    _check(rec[0], KIND_POSE, "pose")
    n = int(rec["n_pairs"][0])
    if len(rec) != 2 * n or sorted(rec["agent"].tolist()) != list(range(2 * n)):
        raise ValueError(f"a snapshot needs one pose per agent (2N = {2 * n}), got agents "
                         f"{sorted(rec['agent'].tolist())[:8]}...")
    rec = rec[np.argsort(rec["agent"])]
    uav, ugv = rec["state"][:n], rec["state"][n:]
    oldest = int(np.argmin(rec["step"]))
    return WorldState(
        uav_pos=uav[:, 0:3], uav_vel=uav[:, 3:6], uav_att=uav[:, 6:9], ugv_pose=ugv[:, 0:3],
        ugv_vel=ugv[:, 3:5], ugv_omega=ugv[:, 5], ugv_offset_pos=ugv[:, 6:8],
        ugv_offset_vel=ugv[:, 8:10], landed=(rec["flags"][:n] & LANDED) > 0,
        landing_signal=bool(rec["flags"][0] & SIGNAL), t=float(rec["t"][oldest]),
        step=int(rec["step"][oldest]), platform_height=platform_height)


_POSE_HEAD = struct.Struct("<4sHBBIIIIq")  # POSE's fields up to step, for the callbacks
_DATA_HEAD = struct.Struct("<4sHBBIHHIIIIq")  # DATA_HEAD's up to stamp


def _check_head(magic: bytes, version: int, kind: int, expected: int, what: str) -> None:
    if magic != MAGIC:
        raise ValueError(f"not an AeroGround edge message ({what}): bad magic")
    if version != SCHEMA_VERSION:
        raise ValueError(f"edge {what} message of schema version {version}; this build reads "
                         f"version {SCHEMA_VERSION}")
    if kind != expected:
        raise ValueError(f"expected an edge {what} message, got kind {kind}")


def pose_header(message: bytes) -> tuple[int, int, int, int]:
    """(agent, n_pairs, episode, step) of one pose message (checked)."""
    if len(message) != POSE.itemsize:
        raise ValueError(f"a pose message has {POSE.itemsize} bytes, got {len(message)}")
    magic, version, kind, _, agent, n_pairs, episode, _, step = _POSE_HEAD.unpack_from(message)
    _check_head(magic, version, kind, KIND_POSE, "pose")
    return agent, n_pairs, episode, step


def encode_data(data: ConstraintData, episode: int, watcher_us: int = 0) -> list[bytes]:
    """Every agent's data message (2N,) of ``data``, computed on a snapshot of ``episode``."""
    m = len(data.count)
    real = data.kind != PAD
    width = data.kind.shape[1]
    last = (np.where(real.any(axis=1), width - np.argmax(real[:, ::-1], axis=1), 0) if width
            else np.zeros(m, dtype=np.intp))  # the slots up to the last real one
    head = np.zeros(m, dtype=DATA_HEAD)
    head["magic"], head["version"], head["kind"] = MAGIC, SCHEMA_VERSION, KIND_DATA
    head["agent"], head["slots"], head["count"] = np.arange(m), last, data.count
    head["episode"], head["stamp"], head["overflow"] = episode, data.stamp, data.overflow
    head["limit"], head["speed_cap"] = data.limit, data.speed_cap
    head["watcher_us"] = min(int(watcher_us), 2**32 - 1)
    slots = np.zeros(data.kind.shape, dtype=SLOT)
    slots["kind"], slots["shared"], slots["other"] = data.kind, data.shared, data.other
    slots["point"], slots["vel"], slots["escape"] = data.point, data.vel, data.escape
    heads = head.tobytes()
    h = DATA_HEAD.itemsize
    return [heads[k * h:(k + 1) * h] + slots[k, :last[k]].tobytes() for k in range(m)]


def decode_data(messages: Sequence[bytes], n_agents: int
                ) -> tuple[Array, Array, ConstraintData]:
    """Data messages of one episode, some agents -> (agents (K,), the Watcher's CPU per
    snapshot (K,) us, a ConstraintData of all ``n_agents`` rows where the K agents' rows are
    their newest messages' (highest ``stamp``) and the others' empty)."""
    h = DATA_HEAD.itemsize
    heads = np.frombuffer(b"".join(m[:h] for m in messages), dtype=DATA_HEAD)
    if len(heads):
        _check(heads[0], KIND_DATA, "data")
    if (heads["magic"] != MAGIC).any() or (heads["version"] != SCHEMA_VERSION).any():
        raise ValueError("a data message of another schema or not an edge message")
    sizes = np.array([len(m) for m in messages])
    if np.any(sizes != h + heads["slots"].astype(np.int64) * SLOT.itemsize):
        raise ValueError("a data message's length does not match its slot count")
    if np.any(heads["agent"] >= n_agents):
        raise ValueError(f"a data message names an agent beyond the {n_agents} of this run")
    order = np.lexsort((heads["stamp"], heads["agent"]))  # per agent, newest last
    agent = heads["agent"][order].astype(np.intp)
    newest = np.append(agent[1:] != agent[:-1], True)
    pick = order[newest]
    agents = heads["agent"][pick].astype(np.intp)
    width = int(heads["slots"][pick].max(initial=0))
    kind = np.full((n_agents, width), PAD, dtype=np.int8)
    other = np.full((n_agents, width), -1, dtype=np.int64)
    point, vel, escape = (np.zeros((n_agents, width, 3)) for _ in range(3))
    shared = np.zeros((n_agents, width), dtype=bool)
    for a, k in zip(agents.tolist(), pick.tolist(), strict=True):
        s = np.frombuffer(messages[k], dtype=SLOT, offset=h)
        c = len(s)
        kind[a, :c], shared[a, :c], other[a, :c] = s["kind"], s["shared"] > 0, s["other"]
        point[a, :c], vel[a, :c], escape[a, :c] = s["point"], s["vel"], s["escape"]
    count = np.zeros(n_agents, dtype=np.int64)
    overflow, limit, stamp = (np.zeros(n_agents, dtype=np.int64) for _ in range(3))
    speed_cap = np.full(n_agents, np.inf)
    hp = heads[pick]
    count[agents], overflow[agents], limit[agents] = hp["count"], hp["overflow"], hp["limit"]
    stamp[agents], speed_cap[agents] = hp["stamp"], hp["speed_cap"]
    return agents, hp["watcher_us"].astype(np.int64), ConstraintData(
        kind, other, point, vel, shared, count, overflow, limit, stamp, speed_cap, escape)


def data_header(message: bytes) -> tuple[int, int, int]:
    """(agent, episode, stamp) of one data message (checked)."""
    if len(message) < DATA_HEAD.itemsize:
        raise ValueError(f"a data message has at least {DATA_HEAD.itemsize} bytes, got "
                         f"{len(message)}")
    magic, version, kind, _, agent, _, _, episode, _, _, _, stamp = _DATA_HEAD.unpack_from(
        message)
    _check_head(magic, version, kind, KIND_DATA, "data")
    return agent, episode, stamp
