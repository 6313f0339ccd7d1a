"""Observation vectors: one fixed-size float32 layout shared by UAVs and UGVs.

Both kinds use the same slots (UGV z components are 0), so one parameter-shared policy can read
either; slot 0 says which kind it is. Rows follow ``possible_agents`` order: uav_0..uav_{N-1},
ugv_0..ugv_{N-1}. "Controlled point": a UAV's centre; a UGV's NID offset point (``eq:NID``), at the
platform height. "Body point": a UAV's centre; a UGV's platform-top centre (x_g, y_g, H).

| index        | name              | field                                                         |
|--------------|-------------------|---------------------------------------------------------------|
| 0            | is_uav            | is_uav (1 UAV, 0 UGV)                                         |
| 1            | landing_signal    | landing signal (1 after the signal)                           |
| 2:5          | control_pos       | own controlled point, world frame, m                          |
| 5:8          | control_vel       | own controlled-point velocity, m/s                            |
| 8:10         | heading           | own heading (cos, sin): UGV theta, UAV yaw psi                |
| 10:13        | setpoint_rel      | setpoint - controlled point, m                                |
| 13:16        | setpoint_vel      | setpoint velocity (feed-forward), m/s                         |
| 16:19        | partner_rel_pos   | partner body point - own body point, m                        |
| 19:22        | partner_vel       | partner body-point velocity, m/s                              |
| 22:24        | partner_heading   | partner heading (cos, sin)                                    |
| 24           | docked            | UAV of this pair docked (0 or 1)                              |
| 25:30        | box_dist          | distances to the box bounds of ``eq:box_cons`` (see below), m |
| 30           | progress          | episode progress t / (max_cycles dt)                          |
| 31 + 8k : +3 | neighbour.rel_pos | neighbour k body point - own body point, m                    |
| 34 + 8k : +3 | neighbour.rel_vel | neighbour k velocity - own body-point velocity, m/s           |
| 37 + 8k      | neighbour.is_uav  | neighbour k is a UAV                                          |
| 38 + 8k      | neighbour.present | neighbour k present (0: zero padding)                         |

The names are the fields of :data:`LAYOUT` (an :class:`ObservationLayout`), which the writer
(:func:`build_observations`) and every reader (the policies of :mod:`agents`) index with, e.g.
``obs[:, LAYOUT.setpoint_rel]``; ``LAYOUT.neighbours(obs)`` is the (n, K, 8) view of the
neighbour blocks, indexed with ``LAYOUT.neighbour.rel_pos`` etc. A test checks this table
against the object.

Box distances: (x - x_lo, x_hi - x, y - y_lo, y_hi - y, z_hi - z) of the controlled point to
``EnvConfig.uav_box`` / ``ugv_box`` (a UGV's z slot is 0). Neighbours k = 0..K-1 are the K nearest
other bodies, nearest first, the partner excluded (it has its own slots).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields
from functools import cached_property
from typing import Any

import numpy as np

from aeroground_env import kernels
from aeroground_env.config import EnvConfig
from aeroground_env.pairs import NearestList, TreeSource, sort_by_distance, tree_of
from aeroground_env.state import COPY_SPACING

Array = np.ndarray
Index = int | slice
"""A field's place in a vector: an int (one value: ``obs[:, i]`` is (n,)) or a slice (``obs[:, s]``
is (n, width))."""


def _span(index: Index) -> tuple[int, int]:
    """(start, stop) of a field."""
    if isinstance(index, slice):
        return index.start, index.stop
    return index, index + 1


def _spans(layout: object) -> dict[str, tuple[int, int]]:
    """(start, stop) of every int or slice field of a layout dataclass, in declaration order."""
    out = {}
    for f in fields(layout):  # type: ignore[arg-type]
        value = getattr(layout, f.name)
        if isinstance(value, int | slice) and not isinstance(value, bool):
            out[f.name] = _span(value)
    return out


def _show(span: tuple[int, int] | None) -> str:
    return "absent" if span is None else f"{span[0]}:{span[1]}"


def _check_tiling(name: str, spans: Mapping[str, tuple[int, int]]) -> int:
    """The size of a layout whose fields tile [0, size) in order; ValueError otherwise."""
    end = 0
    for field, (start, stop) in spans.items():
        if start != end or stop <= start:
            raise ValueError(f"{name}.{field} spans {start}:{stop}, expected to start at {end}")
        end = stop
    return end


@dataclass(frozen=True)
class NeighbourBlock:
    """The layout of one neighbour's block (offsets inside the block; see the module table)."""

    rel_pos: slice
    """Neighbour body point - own body point, m (3)."""
    rel_vel: slice
    """Neighbour velocity - own body-point velocity, m/s (3)."""
    is_uav: int
    """1 when the neighbour is a UAV."""
    present: int
    """1 when the slot holds a neighbour (0: zero padding)."""

    def __post_init__(self) -> None:
        _check_tiling("NeighbourBlock", _spans(self))

    @cached_property
    def size(self) -> int:
        """Values per neighbour."""
        return _check_tiling("NeighbourBlock", _spans(self))


@dataclass(frozen=True)
class ObservationLayout:
    """Where each quantity sits in an observation vector (the module table, as one object).

    Every field but ``version`` and ``neighbour`` is the index (int) or slice of one quantity
    of the base part, the fields tiling ``[0, base_dim)`` in order; ``neighbour`` is the layout
    of each of the K neighbour blocks that follow. ``version`` names the layout (saved in
    checkpoints next to the field spans).
    """

    version: str
    is_uav: int
    landing_signal: int
    control_pos: slice
    control_vel: slice
    heading: slice
    setpoint_rel: slice
    setpoint_vel: slice
    partner_rel_pos: slice
    partner_vel: slice
    partner_heading: slice
    docked: int
    box_dist: slice
    progress: int
    neighbour: NeighbourBlock

    def __post_init__(self) -> None:
        _check_tiling("ObservationLayout", _spans(self))

    @cached_property
    def base_dim(self) -> int:
        """Size of the base part (everything before the neighbour blocks)."""
        return _check_tiling("ObservationLayout", _spans(self))

    def dim(self, n_neighbors: int) -> int:
        """Length of the observation vector for K = n_neighbors."""
        return self.base_dim + self.neighbour.size * n_neighbors

    def n_neighbors(self, dim: int) -> int:
        """K of an observation of length ``dim`` (ValueError if no K gives that length)."""
        k, rest = divmod(dim - self.base_dim, self.neighbour.size)
        if k < 0 or rest:
            raise ValueError(f"an observation of {dim} values does not fit the layout "
                             f"{self.base_dim} + {self.neighbour.size} K")
        return k

    def neighbours(self, obs: Array) -> Array:
        """The neighbour blocks (n, K, neighbour.size) of stacked observations (n, D)."""
        k = self.n_neighbors(obs.shape[1])
        return obs[:, self.base_dim:].reshape(len(obs), k, self.neighbour.size)

    def spans(self) -> dict[str, tuple[int, int]]:
        """(start, stop) of every field by name, the base fields then ``neighbour.<field>``
        (offsets inside a block)."""
        return {**_spans(self),
                **{f"neighbour.{name}": span for name, span in _spans(self.neighbour).items()}}

    def as_dict(self) -> dict[str, Any]:
        """JSON view: ``{"version": ..., "fields": {name: [start, stop], ...}}``."""
        return {"version": self.version,
                "fields": {name: list(span) for name, span in self.spans().items()}}

    def difference(self, saved: Mapping[str, Any]) -> str | None:
        """None when ``saved`` (an :meth:`as_dict`, e.g. from a checkpoint) places every field
        by name where this layout does; otherwise a sentence naming the first field that differs
        (or is missing on either side). ``version`` is a label and is not compared."""
        theirs = {name: tuple(span) for name, span in saved.get("fields", {}).items()}
        mine = self.spans()
        for name in [*mine, *(n for n in theirs if n not in mine)]:
            if theirs.get(name) != mine.get(name):
                return (f"field {name!r} is at {_show(theirs.get(name))} in the saved layout "
                        f"{saved.get('version')!r}, at {_show(mine.get(name))} in the env's "
                        f"{self.version!r}")
        return None

    def check(self, saved: Mapping[str, Any] | None, source: str) -> None:
        """Raise ValueError (naming ``source`` and the first differing field) when the layout
        ``saved`` with a checkpoint differs from this one; None (no layout saved) passes."""
        difference = None if saved is None else self.difference(saved)
        if difference is not None:
            raise ValueError(f"{source} was made for another observation layout: {difference}")


def _packed(widths: Mapping[str, int]) -> dict[str, Index]:
    """Consecutive fields of the given widths from 0 (width 1: an int index)."""
    out: dict[str, Index] = {}
    start = 0
    for name, width in widths.items():
        out[name] = start if width == 1 else slice(start, start + width)
        start += width
    return out


LAYOUT = ObservationLayout(
    version="aeroground-obs-v1",
    neighbour=NeighbourBlock(**_packed({"rel_pos": 3, "rel_vel": 3, "is_uav": 1,
                                        "present": 1})),  # type: ignore[arg-type]
    **_packed({"is_uav": 1, "landing_signal": 1, "control_pos": 3, "control_vel": 3,
               "heading": 2, "setpoint_rel": 3, "setpoint_vel": 3, "partner_rel_pos": 3,
               "partner_vel": 3, "partner_heading": 2, "docked": 1, "box_dist": 5,
               "progress": 1}),  # type: ignore[arg-type]
)
"""The observation layout of every AeroGround env (the module table)."""

BASE_DIM = LAYOUT.base_dim
"""Size of the base part, 31."""
NEIGHBOUR_DIM = LAYOUT.neighbour.size
"""Values per neighbour block, 8."""


def observation_bound(config: EnvConfig) -> float:
    """A finite bound on every observation entry: positions and offsets stay within the room
    (twice its largest extent), speeds within 10 m/s."""
    return float(2 * max(*config.room_extent, config.room_height) + 10.0)


def observation_dim(n_neighbors: int) -> int:
    """Length of the observation vector for K = n_neighbors."""
    return LAYOUT.dim(n_neighbors)


@dataclass(frozen=True)
class ObservationInputs:
    """Everything the observation needs, stacked over all 2N agents in ``possible_agents`` order.

    is_uav (2N,) bool; control_pos, control_vel (2N, 3); heading (2N, 2) cos/sin; body_pos,
    body_vel (2N, 3); setpoint_pos, setpoint_vel (2N, 3); partner (2N,) index of the pair partner;
    docked (2N,) bool (the pair's UAV docked); box_dist (2N, 5); landing_signal, progress: one
    value for all, or (2N,) per agent (a view of several copies of a batched world).
    """

    is_uav: Array
    control_pos: Array
    control_vel: Array
    heading: Array
    body_pos: Array
    body_vel: Array
    setpoint_pos: Array
    setpoint_vel: Array
    partner: Array
    docked: Array
    box_dist: Array
    landing_signal: bool | Array
    progress: float | Array


def nearest_neighbours(tree: TreeSource, tree_points: Array, partner: Array, k: int,
                       kept: NearestList | None = None, copy_pairs: int | None = None) -> Array:
    """Indices (2N, k) of each agent's k nearest others (itself and its partner excluded), nearest
    first, -1 where fewer exist. ``tree`` (or the function that gives it, called only where
    it is queried) is built over ``tree_points`` (2N, 3) or, in a view of
    several copies of a batched world, (2N, 4) (:attr:`WorldState.tree_points`): bodies of other
    copies are never neighbours. ``kept``: a list of candidates kept over steps that gives the
    tree's answer from fewer queries (:class:`~aeroground_env.pairs.NearestList`).
    ``copy_pairs``: the pairs n of a copy (the view's pairs in whole copies, in order); where a
    copy's 2n agents are no more than the k + 2 the tree is asked for, every agent's answer is
    its copy's agents by distance (the tree's, but for the order among exactly equal
    distances, which it leaves unspecified), without the tree."""
    n = len(tree_points)
    if k == 0:
        return np.zeros((n, 0), dtype=np.intp)
    want = min(k + 2, n)
    if copy_pairs is not None and 2 * copy_pairs <= want:
        idx = _copy_mates_by_distance(tree_points[:, :3], copy_pairs)
        dist = None
    else:
        dist, idx = (tree_of(tree).query(tree_points, k=want) if kept is None
                     else kept.query(tree, tree_points, want))
        idx, dist = idx.reshape(n, want), dist.reshape(n, want)
    slots = kernels.call(n, "neighbour_slots", idx, dist, partner, k, COPY_SPACING / 2)
    if slots is not None:  # the same slots
        return slots
    rows = np.arange(n)[:, None]
    keep = (idx != rows) & (idx != partner[:, None]) & (idx < n)
    if dist is not None:
        keep &= dist < COPY_SPACING / 2
    # the kept ones in their order (nearest first), then -1: each kept entry goes to its rank
    # among the kept of its row (a stable sort of short rows, without the sort's per-row cost)
    rank = np.cumsum(keep, axis=1) - 1
    put = keep & (rank < k)
    out = np.full((n, k), -1, dtype=idx.dtype)
    out[np.nonzero(put)[0], rank[put]] = idx[put]
    return out


def _copy_mates_by_distance(points: Array, copy_pairs: int) -> Array:
    """Every agent's (2Q,) copy-mates, itself included, nearest first (2Q, 2n): the view's pairs
    are whole copies of ``copy_pairs`` pairs in order (UAV rows, then UGV rows). Squared
    distances summed coordinate by coordinate as the k-d tree sums them."""
    q = len(points) // 2
    if q % copy_pairs:
        raise ValueError(f"a view of {q} pairs is not whole copies of {copy_pairs} pairs")
    copy = (np.arange(2 * q) % q) // copy_pairs
    mates = (copy[:, None] * copy_pairs
             + np.concatenate([np.arange(copy_pairs), q + np.arange(copy_pairs)])[None, :])
    return sort_by_distance(points, mates)[1]


def build_observations(inp: ObservationInputs, neighbours: Array) -> Array:
    """Assemble the observation matrix (2N, 31 + 8K) float32 laid out as :data:`LAYOUT`.
    Large sets take the compiled kernel where :mod:`aeroground_env.kernels` chose it (the same
    values)."""
    obs = kernels.call(len(inp.is_uav), "observations", inp, neighbours)
    if obs is not None:
        return obs
    n, k, at = len(inp.is_uav), neighbours.shape[1], LAYOUT
    obs = np.zeros((n, at.dim(k)), dtype=np.float32)
    obs[:, at.is_uav] = inp.is_uav
    obs[:, at.landing_signal] = inp.landing_signal
    obs[:, at.control_pos] = inp.control_pos
    obs[:, at.control_vel] = inp.control_vel
    obs[:, at.heading] = inp.heading
    obs[:, at.setpoint_rel] = inp.setpoint_pos - inp.control_pos
    obs[:, at.setpoint_vel] = inp.setpoint_vel
    # gathers by take: 2-10x faster than fancy indexing (docs/speed.md), the same values
    obs[:, at.partner_rel_pos] = inp.body_pos.take(inp.partner, axis=0) - inp.body_pos
    obs[:, at.partner_vel] = inp.body_vel.take(inp.partner, axis=0)
    obs[:, at.partner_heading] = inp.heading.take(inp.partner, axis=0)
    obs[:, at.docked] = inp.docked
    obs[:, at.box_dist] = inp.box_dist
    obs[:, at.progress] = inp.progress
    if k:
        present = neighbours >= 0
        everyone = bool(present.all())  # then the products by present change no bit
        j = neighbours if everyone else np.where(present, neighbours, 0)
        nb = at.neighbour
        view = obs[:, at.base_dim:]
        block = view.reshape(n, k, nb.size)  # a view of obs (each row's tail is contiguous)
        rel_pos = inp.body_pos.take(j, axis=0) - inp.body_pos[:, None, :]
        rel_vel = inp.body_vel.take(j, axis=0) - inp.body_vel[:, None, :]
        if not everyone:
            rel_pos *= present[..., None]
            rel_vel *= present[..., None]
        block[:, :, nb.rel_pos] = rel_pos
        block[:, :, nb.rel_vel] = rel_vel
        block[:, :, nb.is_uav] = inp.is_uav.take(j) & present
        block[:, :, nb.present] = present
        if not np.may_share_memory(block, obs):  # a NumPy that copied instead
            view[...] = block.reshape(n, k * nb.size)
    return obs
