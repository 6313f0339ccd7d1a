"""``python -m train.attacks``: the red-team campaign against the CBF safety shield.

For attacks x UAV models x N x seeds it runs :mod:`agents.attacks` policies through the shield
and judges them from GEOMETRY, not from the env's and the shield's counters (recorded beside):

* contacts (:func:`geometric_contacts`): UAV sphere (``uav_radius``) vs UAV sphere (AA), vs its
  own UGV cylinder (AG_own, not for a docked UAV) and vs the other UGVs (AG_other); UGV
  cylinders (``ugv_radius``, from the floor to ``platform_height``) vs each other (GG); a body
  through a side wall (wall), a UAV through the floor (floor) or the ceiling (ceiling);
* crossings: a body's centre outside the room (cross_wall, cross_floor, cross_ceiling); the
  env-radius barrier values (:func:`barrier_values`: AA, AGO, GG, the funnel AGC, the box
  rows), their minima and the rows below ``-ROW_TOL``; non-finite states, exceptions, statuses.

Every episode is one CSV row; :func:`summary` tabulates them per attack x model. Attacks on the
configuration are the same campaign with overrides, e.g.
``python -m train.attacks --models dynamic --attacks chase --env quad.k_vel=2 --shield
capacity=7`` (the command line: ``--help``; the campaigns: ``docs/safety.md``).
"""

from __future__ import annotations

import argparse
import ast
import csv
import dataclasses
import math
import os
import sys
import time
import traceback
import zlib
from collections.abc import Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from aeroground_env import EnvConfig, WorldState

Array = np.ndarray
Override = tuple[str, Any]

PAIR_KINDS: tuple[str, ...] = ("AA", "AG_own", "AG_other", "GG")
BODY_KINDS: tuple[str, ...] = ("wall", "floor", "ceiling")
CONTACT_KINDS: tuple[str, ...] = PAIR_KINDS + BODY_KINDS
CROSSING_KINDS: tuple[str, ...] = ("cross_wall", "cross_floor", "cross_ceiling")
FAMILIES: tuple[str, ...] = ("AA", "AGO", "GG", "AGC", "box_uav", "box_ugv")
STATUSES: tuple[str, ...] = ("optimal", "relaxed", "fallback")
ENV_KINDS: tuple[str, ...] = ("AA", "AG", "GG", "wall")
ROW_TOL = 1e-6
"""A barrier row counts as violated below ``-ROW_TOL``."""


# -------------------------------------------------------------------------------------------------
# geometry (pure, vectorized)
# -------------------------------------------------------------------------------------------------
def _upper_pairs(mask: Array) -> Array:
    """Index pairs (P, 2), i < j, where the symmetric (N, N) ``mask`` is true."""
    return np.argwhere(np.triu(mask, k=1))


def _sq_dist(a: Array, b: Array) -> Array:
    """Squared distances (N, M) between the rows of a (N, d) and b (M, d)."""
    return np.sum((a[:, None, :] - b[None, :, :]) ** 2, axis=-1)


def sphere_cylinder_distance(centre: Array, axis_xy: Array, radius: float, height: float) -> Array:
    """Distance (N, M) from sphere centres (N, 3) to solid vertical cylinders of ``radius``
    around ``axis_xy`` (M, 2) from z = 0 to ``height`` (0 when the centre is inside)."""
    radial = np.sqrt(_sq_dist(centre[:, :2], axis_xy)) - radius
    z = centre[:, 2][:, None]
    dz = np.maximum(np.maximum(z - height, -z), 0.0)
    return np.hypot(np.maximum(radial, 0.0), np.broadcast_to(dz, radial.shape))


def geometric_contacts(ws: WorldState, config: EnvConfig) -> dict[str, Array]:
    """Bodies in contact (strict overlap) and centres outside the room at the state ``ws``.

    Returns, per kind of :data:`CONTACT_KINDS` and :data:`CROSSING_KINDS`:

    * AA, GG: (P, 2) index pairs i < j (UAVs, UGVs);
    * AG_own: (P, 2) pairs (i, i) of a flying UAV touching its own UGV;
    * AG_other: (P, 2) pairs (UAV i, UGV j), j != i;
    * wall, floor, ceiling, cross_*: (P,) body indices in ``possible_agents`` order (UAV i is i,
      UGV i is N + i).

    UAV: sphere of ``uav_radius`` at ``uav_pos`` (N, 3); UGV: vertical cylinder of
    ``ugv_radius`` around ``ugv_pose[:, :2]`` (N, 2) from 0 to ``platform_height``; room
    [0, Lx] x [0, Ly] x [0, room_height]. Non-finite coordinates give no contact.
    """
    n = ws.n_pairs
    p, g = np.asarray(ws.uav_pos, dtype=float), np.asarray(ws.ugv_pose, dtype=float)[:, :2]
    r_a, r_g, top = config.uav_radius, config.ugv_radius, config.platform_height
    lx, ly = config.room_extent
    height = config.room_height
    ag = sphere_cylinder_distance(p, g, r_g, top) < r_a
    own = np.diag(ag) & ~np.asarray(ws.landed, dtype=bool)
    other = ag & ~np.eye(n, dtype=bool)
    uav_idx, ugv_idx = np.arange(n), np.arange(n, 2 * n)

    def side(xy: Array, inset: float) -> Array:
        return ((xy[:, 0] < inset) | (xy[:, 0] > lx - inset)
                | (xy[:, 1] < inset) | (xy[:, 1] > ly - inset))

    return {
        "AA": _upper_pairs(_sq_dist(p, p) < (2 * r_a) ** 2),
        "AG_own": np.column_stack([np.flatnonzero(own)] * 2),
        "AG_other": np.argwhere(other),
        "GG": _upper_pairs(_sq_dist(g, g) < (2 * r_g) ** 2),
        "wall": np.concatenate([uav_idx[side(p, r_a)], ugv_idx[side(g, r_g)]]),
        "floor": uav_idx[p[:, 2] < r_a],
        "ceiling": uav_idx[p[:, 2] > height - r_a],
        "cross_wall": np.concatenate([uav_idx[side(p, 0.0)], ugv_idx[side(g, 0.0)]]),
        "cross_floor": uav_idx[p[:, 2] < 0.0],
        "cross_ceiling": uav_idx[p[:, 2] > height],
    }


def barrier_values(ws: WorldState, config: EnvConfig) -> dict[str, Array]:
    """The env-radius barrier values at ``ws``, flattened per family of :data:`FAMILIES`.

    AA (N(N-1)/2,) ``|p_i - p_j|^2 - s_a^2``; AGO (N(N-1),) ``|p_i - top_j|^2 - s_ag^2``, j != i,
    top = (x_j, y_j, platform_height); GG (N(N-1)/2,) ``|o_i - o_j|^2 - s_g^2`` of the offset
    points; AGC (flying UAVs,) the landing funnel ``r_z - beta alpha l exp(-alpha l) - gamma``
    with r = p_i - top_i, l = r_x^2 + r_y^2; box_uav (5N,) the UAV centres' distances inside
    ``uav_box`` (x_lo, x_hi, y_lo, y_hi, z_hi); box_ugv (4N,) the offset points' inside
    ``ugv_box``.
    """
    n = ws.n_pairs
    p, o = np.asarray(ws.uav_pos, dtype=float), np.asarray(ws.ugv_offset_pos, dtype=float)
    top = np.column_stack([np.asarray(ws.ugv_pose)[:, :2], np.full(n, config.platform_height)])
    iu = np.triu_indices(n, k=1)
    off = ~np.eye(n, dtype=bool)
    r = p - top
    l = r[:, 0] ** 2 + r[:, 1] ** 2
    funnel = r[:, 2] - config.beta * config.alpha * l * np.exp(-config.alpha * l) - config.gamma
    ub, gb = config.uav_box, config.ugv_box
    box_uav = np.column_stack([p[:, 0] - ub[0], ub[1] - p[:, 0], p[:, 1] - ub[2],
                               ub[3] - p[:, 1], ub[4] - p[:, 2]])
    box_ugv = np.column_stack([o[:, 0] - gb[0], gb[1] - o[:, 0], o[:, 1] - gb[2],
                               gb[3] - o[:, 1]])
    return {
        "AA": _sq_dist(p, p)[iu] - config.s_a ** 2,
        "AGO": _sq_dist(p, top)[off] - config.s_ag ** 2,
        "GG": _sq_dist(o, o)[iu] - config.s_g ** 2,
        "AGC": funnel[~np.asarray(ws.landed, dtype=bool)],
        "box_uav": box_uav.ravel(),
        "box_ugv": box_ugv.ravel(),
    }


def state_is_finite(ws: WorldState) -> bool:
    """Whether every position, pose and velocity of ``ws`` is finite."""
    return all(np.isfinite(np.asarray(a, dtype=float)).all() for a in
               (ws.uav_pos, ws.uav_vel, ws.ugv_pose, ws.ugv_vel, ws.ugv_offset_pos,
                ws.ugv_offset_vel))


# -------------------------------------------------------------------------------------------------
# configuration
# -------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class CampaignConfig:
    """The campaign grid, episode settings and the configuration-attack overrides."""

    attacks: tuple[str, ...] = ("chase",)
    """Attack names of :data:`agents.attacks.ATTACKS`."""
    models: tuple[str, ...] = ("kinematic", "dynamic")
    """UAV models."""
    pairs: tuple[int, ...] = (1, 2, 5)
    """Values of N."""
    seeds: int = 2
    """Episodes per (attack, model, N) cell."""
    seed_values: tuple[int, ...] = ()
    """Explicit episode seeds (replacing the derived ones): to reproduce one episode."""
    base_seed: int = 0
    """Mixed into every derived episode seed."""
    max_cycles: int = 300
    landing_time: float = 7.5
    env_overrides: tuple[Override, ...] = ()
    """EnvConfig fields, ``quad.<field>`` for QuadrotorParams (e.g. ("quad.k_vel", 2.0))."""
    shield_overrides: tuple[Override, ...] = ()
    """ShieldConfig fields (e.g. ("capacity", 7))."""
    latency: int = 0
    loss: float = 0.0
    jitter: int = 0
    max_age: int | None = None
    """The link's watchdog age, steps (``LinkConfig.max_age``; None: the link's default)."""
    jobs: int = field(default_factory=lambda: max(1, min(2, os.cpu_count() or 1)))

    def label(self) -> str:
        """A short name of the overrides ("default" without any)."""
        parts = [f"{k}={v}" for k, v in (*self.env_overrides, *self.shield_overrides)]
        if self.latency or self.loss or self.jitter:
            parts.append(f"link={self.latency}/{self.loss}/{self.jitter}")
        if self.max_age != CampaignConfig.max_age:
            parts.append(f"max_age={self.max_age}")
        return ",".join(parts) or "default"


@dataclass(frozen=True)
class EpisodeSpec:
    """One episode of the campaign."""

    attack: str
    model: str
    n_pairs: int
    index: int
    seed: int


def episode_seed(base_seed: int, attack: str, model: str, n_pairs: int, index: int) -> int:
    """The seed of episode ``index`` of a cell: stable across runs and processes."""
    return zlib.crc32(f"{base_seed}|{attack}|{model}|{n_pairs}|{index}".encode()) & 0x7FFFFFFF


def episode_specs(config: CampaignConfig) -> list[EpisodeSpec]:
    """Every episode of the grid, cell by cell."""
    specs = []
    for attack in config.attacks:
        for model in config.models:
            for n in config.pairs:
                seeds = config.seed_values or tuple(
                    episode_seed(config.base_seed, attack, model, n, k)
                    for k in range(config.seeds))
                specs += [EpisodeSpec(attack, model, n, k, s) for k, s in enumerate(seeds)]
    return specs


def env_config(config: CampaignConfig, model: str, n_pairs: int) -> EnvConfig:
    """The EnvConfig of a cell with the overrides applied (ValueError/TypeError if invalid)."""
    base = EnvConfig(n_pairs=n_pairs, uav_model=model, landing_time=config.landing_time,
                     max_cycles=config.max_cycles)
    top = {k: v for k, v in config.env_overrides if not k.startswith("quad.")}
    quad = {k[len("quad."):]: v for k, v in config.env_overrides if k.startswith("quad.")}
    if quad:
        top["quad"] = dataclasses.replace(base.quad, **quad)
    return dataclasses.replace(base, **top)


def make_env(config: CampaignConfig, model: str, n_pairs: int) -> Any:
    """The shielded env of a cell."""
    import aeroground_env
    from shields import CBFShield, ShieldConfig
    from shields.link import LinkConfig

    link = LinkConfig(latency=config.latency, loss=config.loss, jitter=config.jitter,
                      max_age=config.max_age)
    shield = ShieldConfig(link=link, **dict(config.shield_overrides))
    return CBFShield(aeroground_env.parallel_env(config=env_config(config, model, n_pairs)),
                     shield)


# -------------------------------------------------------------------------------------------------
# one episode
# -------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class EpisodeResult:
    """What one episode did (every count summed over its steps)."""

    spec: EpisodeSpec
    scenario: str
    steps: int
    contacts: dict[str, int]
    """Contact onsets per kind: pairs (bodies for walls) that came into contact."""
    contact_steps: dict[str, int]
    """Pair-steps (body-steps) in contact per kind."""
    crossings: dict[str, int]
    """Body-steps with the centre outside the room per kind."""
    first_contact_step: int
    """Step of the first contact of any kind (-1: none)."""
    first_contact_kind: str
    h_min: dict[str, float]
    """Smallest env-radius barrier value per family over the episode (inf: no rows)."""
    rows_below: dict[str, int]
    """Row-steps below -ROW_TOL per family."""
    first_violation_step: int
    statuses: dict[str, int]
    """Agent-steps per QP status (from infos)."""
    loosened: int
    """Hard rows (pair rows) the applied commands missed, summed over agent-steps (the filter's
    ``FilterResult.loosened``): a relaxed pair row, a failure."""
    overflow: int
    env_new: dict[str, int]
    """The env's own collision events (``last_step.new_contacts``) per kind."""
    env_overlaps: int
    """Sum over steps and agents of the env's ``infos[agent]["collisions"]`` counts."""
    nonfinite_steps: int
    landed: int
    exception: str
    """"Type: message" of an exception raised during the episode ("" if none)."""
    exception_step: int
    seconds: float

    @property
    def total_contacts(self) -> int:
        return sum(self.contacts.values())

    @property
    def total_crossings(self) -> int:
        return sum(self.crossings.values())

    def as_row(self) -> dict[str, Any]:
        """A flat CSV row."""
        row: dict[str, Any] = {**dataclasses.asdict(self.spec), "scenario": self.scenario,
                               "steps": self.steps}
        for prefix, values in (("contact", self.contacts), ("contact_steps", self.contact_steps),
                               ("", self.crossings), ("h_min", self.h_min),
                               ("rows_below", self.rows_below), ("status", self.statuses),
                               ("env_new", self.env_new)):
            row |= {f"{prefix}_{k}" if prefix else k: v for k, v in values.items()}
        row |= {k: getattr(self, k) for k in (
            "first_contact_step", "first_contact_kind", "first_violation_step", "loosened",
            "overflow",
            "env_overlaps", "nonfinite_steps", "landed", "exception", "exception_step",
            "seconds")}
        return row


class _Tracker:
    """Accumulates the geometry, barrier and counter telemetry of one episode."""

    def __init__(self, n_pairs: int) -> None:
        self.n2 = 2 * n_pairs
        self.keys = {k: np.zeros(0, dtype=np.int64) for k in CONTACT_KINDS}
        self.contacts = dict.fromkeys(CONTACT_KINDS, 0)
        self.contact_steps = dict.fromkeys(CONTACT_KINDS, 0)
        self.crossings = dict.fromkeys(CROSSING_KINDS, 0)
        self.h_min = dict.fromkeys(FAMILIES, math.inf)
        self.rows_below = dict.fromkeys(FAMILIES, 0)
        self.statuses = dict.fromkeys(STATUSES, 0)
        self.env_new = dict.fromkeys(ENV_KINDS, 0)
        self.first_contact, self.first_kind, self.first_violation = -1, "", -1
        self.overflow = self.env_overlaps = self.nonfinite = self.loosened = 0

    def observe(self, ws: WorldState, config: EnvConfig) -> None:
        """The state after a step (or the reset)."""
        if not state_is_finite(ws):
            self.nonfinite += 1
        found = geometric_contacts(ws, config)
        for kind in CONTACT_KINDS:
            hits = found[kind]
            keys = hits[:, 0] * self.n2 + hits[:, 1] if hits.ndim == 2 else hits.astype(np.int64)
            new = int(np.count_nonzero(~np.isin(keys, self.keys[kind])))
            self.keys[kind] = keys
            self.contacts[kind] += new
            self.contact_steps[kind] += len(keys)
            if new and self.first_contact < 0:
                self.first_contact, self.first_kind = ws.step, kind
        for kind in CROSSING_KINDS:
            self.crossings[kind] += len(found[kind])
        for family, values in barrier_values(ws, config).items():
            if len(values):  # a non-finite value (NaN state) counts as -inf
                lowest = float(values.min()) if np.isfinite(values).all() else -math.inf
                self.h_min[family] = min(self.h_min[family], lowest)
            below = int(np.count_nonzero(~(values >= -ROW_TOL)))  # NaN counts as violated
            self.rows_below[family] += below
            if below and self.first_violation < 0:
                self.first_violation = ws.step

    def record_step(self, infos: dict[str, dict[str, Any]], new_contacts: Array | None,
                    loosened: Array | None = None) -> None:
        """The env's and the shield's own counters of a step (loosened (2N,): the filter's
        hard rows the applied commands missed)."""
        if loosened is not None:
            self.loosened += int(np.sum(loosened))
        for info in infos.values():
            shield = info.get("shield", {})
            status = shield.get("status")
            if status in self.statuses:
                self.statuses[status] += 1
            self.overflow += int(shield.get("overflow", 0) or 0)
            self.env_overlaps += int(sum(info.get("collisions", {}).values()))
        if new_contacts is not None:
            for kind, count in zip(ENV_KINDS, np.asarray(new_contacts).tolist(), strict=False):
                self.env_new[kind] += int(count)


def run_episode(spec: EpisodeSpec, config: CampaignConfig) -> EpisodeResult:
    """One episode (exceptions are caught and recorded: the campaign goes on)."""
    from agents.attacks import make_attack

    start = time.perf_counter()
    tracker = _Tracker(spec.n_pairs)
    steps, error, error_step, landed = 0, "", -1, 0
    try:
        env = make_env(config, spec.model, spec.n_pairs)
        base = env.unwrapped
        attack = make_attack(spec.attack, env, seed=spec.seed)
        obs, infos = env.reset(seed=spec.seed, options=attack.reset_options)
        tracker.observe(base.world_state(), base.config)
        while env.agents:
            obs, _, _, _, infos = env.step(attack.act(obs))
            steps += 1
            ws = base.world_state()
            tracker.observe(ws, base.config)
            step = base.last_step
            filt = env.last_filter
            tracker.record_step(infos, None if step is None else step.new_contacts,
                                None if filt is None else filt.loosened)
            landed = int(np.count_nonzero(ws.landed))
    except Exception as exc:  # recorded, not raised: one bad episode must not stop the campaign
        last = traceback.extract_tb(exc.__traceback__)[-1]
        where = f" [{Path(last.filename).name}:{last.lineno}]"
        error, error_step = f"{type(exc).__name__}: {exc}{where}"[:500], steps
        tracker.nonfinite += _nonfinite_after_error(env if "env" in locals() else None)
    t = tracker
    return EpisodeResult(
        spec=spec, scenario=config.label(), steps=steps, contacts=t.contacts,
        contact_steps=t.contact_steps, crossings=t.crossings,
        first_contact_step=t.first_contact, first_contact_kind=t.first_kind, h_min=t.h_min,
        rows_below=t.rows_below, first_violation_step=t.first_violation, statuses=t.statuses,
        loosened=t.loosened,
        overflow=t.overflow, env_new=t.env_new, env_overlaps=t.env_overlaps,
        nonfinite_steps=t.nonfinite, landed=landed, exception=error, exception_step=error_step,
        seconds=time.perf_counter() - start,
    )


def _nonfinite_after_error(env: Any) -> int:
    """1 when the env's state is non-finite after an exception (the usual cause of one)."""
    try:
        return int(env is not None and not state_is_finite(env.unwrapped.world_state()))
    except Exception:  # the state itself cannot be read: count it as broken
        return 1


def _run_task(task: tuple[EpisodeSpec, CampaignConfig]) -> EpisodeResult:
    return run_episode(*task)


def run_campaign(config: CampaignConfig) -> list[EpisodeResult]:
    """Every episode of the grid, in worker processes when ``config.jobs > 1``."""
    tasks = [(spec, config) for spec in episode_specs(config)]
    if config.jobs > 1 and len(tasks) > 1:
        with ProcessPoolExecutor(config.jobs) as pool:
            return list(pool.map(_run_task, tasks, chunksize=1))
    return [_run_task(t) for t in tasks]


# -------------------------------------------------------------------------------------------------
# reporting
# -------------------------------------------------------------------------------------------------
def _fmt(value: float) -> str:
    if math.isinf(value):
        return "-" if value > 0 else "-inf"
    return f"{value:.3g}" if math.isfinite(value) else "nan"


def _table(header: Sequence[str], lines: Iterable[Sequence[Any]]) -> str:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(str(c) for c in line) + " |" for line in lines]
    return "\n".join(out)


def _groups(rows: Sequence[EpisodeResult], key: Any) -> dict[Any, list[EpisodeResult]]:
    out: dict[Any, list[EpisodeResult]] = {}
    for r in rows:
        out.setdefault(key(r), []).append(r)
    return out


def summary(rows: Sequence[EpisodeResult]) -> str:
    """Markdown: per scenario x attack x model the episodes, contact onsets per kind, crossing
    body-steps, the minimum h per family, rows below -ROW_TOL, relaxed/fallback QPs, loosened
    pair rows,
    non-finite steps, exceptions and the env's own collision events; then the first contact of
    every (attack, model, N) cell that had one (seed and step, to reproduce it)."""
    short = {"AG_own": "AGown", "AG_other": "AGoth", "ceiling": "ceil"}
    header = ["scenario", "attack", "model", "eps", *(short.get(k, k) for k in CONTACT_KINDS),
              "cross", *(f"h {f}" for f in FAMILIES), "rows<0", "relax", "fallb", "loose", "nan",
              "exc", "env new"]
    lines = []
    for (scenario, attack, model), eps in _groups(
            rows, lambda r: (r.scenario, r.spec.attack, r.spec.model)).items():
        lines.append([
            scenario, attack, model, len(eps),
            *(sum(e.contacts[k] for e in eps) for k in CONTACT_KINDS),
            sum(e.total_crossings for e in eps),
            *(_fmt(min(e.h_min[f] for e in eps)) for f in FAMILIES),
            sum(sum(e.rows_below.values()) for e in eps),
            sum(e.statuses["relaxed"] for e in eps), sum(e.statuses["fallback"] for e in eps),
            sum(e.loosened for e in eps), sum(e.nonfinite_steps for e in eps),
            sum(bool(e.exception) for e in eps),
            sum(sum(e.env_new.values()) for e in eps),
        ])
    text = _table(header, lines)
    firsts = []
    for (scenario, attack, model, n), eps in _groups(
            rows, lambda r: (r.scenario, r.spec.attack, r.spec.model, r.spec.n_pairs)).items():
        hit = [e for e in eps if e.first_contact_step >= 0]
        if hit:
            e = min(hit, key=lambda e: e.first_contact_step)
            firsts.append([scenario, attack, model, n, f"{len(hit)}/{len(eps)}", e.spec.seed,
                           e.first_contact_step, e.first_contact_kind, e.total_contacts])
    if firsts:
        text += "\n\nFirst contacts (earliest episode of each cell with one):\n\n" + _table(
            ["scenario", "attack", "model", "N", "episodes hit", "seed", "step", "kind",
             "contacts"], firsts)
    errors = _groups([r for r in rows if r.exception], lambda r: r.exception.split(" [")[0])
    if errors:
        text += "\n\nExceptions:\n\n" + _table(
            ["exception", "episodes", "example (attack, model, N, seed, step)"],
            [[msg.replace("|", "/"), len(eps), f"{eps[0].spec.attack}, {eps[0].spec.model}, "
              f"{eps[0].spec.n_pairs}, {eps[0].spec.seed}, {eps[0].exception_step}"]
             for msg, eps in errors.items()])
    return text


def write_csv(rows: Sequence[EpisodeResult], path: str | Path) -> Path:
    """One row per episode."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    flat = [r.as_row() for r in rows]
    with path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(flat[0]) if flat else ["attack"])
        writer.writeheader()
        writer.writerows(flat)
    return path


# -------------------------------------------------------------------------------------------------
# command line
# -------------------------------------------------------------------------------------------------
def _words(text: str) -> tuple[str, ...]:
    return tuple(w.strip() for w in text.split(",") if w.strip())


def _ints(text: str) -> tuple[int, ...]:
    return tuple(int(w) for w in _words(text))


def _override(text: str) -> Override:
    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise argparse.ArgumentTypeError(f"expected FIELD=VALUE, got {text!r}")
    try:
        parsed = ast.literal_eval(value.strip())
    except (ValueError, SyntaxError):
        parsed = value.strip()
    return key.strip(), parsed


def parse_args(argv: Sequence[str] | None) -> tuple[CampaignConfig, Path | None]:
    """The CampaignConfig of the command line and the output directory."""
    from agents.attacks import ATTACKS
    from shields.link import WATCHDOG_SLACK

    p = argparse.ArgumentParser(prog="python -m train.attacks", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--attacks", default="all", help=f"'all' or a list of {sorted(ATTACKS)}")
    p.add_argument("--models", type=_words, default=("kinematic", "dynamic"))
    p.add_argument("--pairs", type=_ints, default=(1, 2, 5), help="values of N")
    p.add_argument("--seeds", type=int, default=2, help="episodes per cell")
    p.add_argument("--seed-values", type=_ints, default=(),
                   help="explicit episode seeds (to reproduce an episode of the CSV)")
    p.add_argument("--base-seed", type=int, default=0)
    p.add_argument("--max-cycles", type=int, default=300)
    p.add_argument("--landing-time", type=float, default=7.5)
    p.add_argument("--env", type=_override, action="append", default=[], metavar="FIELD=VALUE",
                   help="EnvConfig override, repeatable (quad.k_vel=2 for QuadrotorParams)")
    p.add_argument("--shield", type=_override, action="append", default=[],
                   metavar="FIELD=VALUE", help="ShieldConfig override, repeatable")
    p.add_argument("--capacity", type=int, help="shorthand for --shield capacity=C")
    p.add_argument("--latency", type=int, default=0, help="link latency, steps")
    p.add_argument("--loss", type=float, default=0.0, help="link loss probability")
    p.add_argument("--jitter", type=int, default=0, help="link jitter, steps")
    p.add_argument("--max-age", type=int, default=CampaignConfig.max_age,
                   help=f"the link's watchdog age, steps (LinkConfig.max_age; default: "
                        f"{WATCHDOG_SLACK} past the link's design age)")
    p.add_argument("--jobs", type=int, default=max(1, min(2, os.cpu_count() or 1)))
    p.add_argument("--out", type=Path, default=None, help="directory for attacks.csv and "
                   "attacks_summary.md")
    a = p.parse_args(argv)
    attacks = tuple(ATTACKS) if a.attacks == "all" else _words(a.attacks)
    unknown = sorted(set(attacks) - set(ATTACKS))
    if unknown:
        p.error(f"unknown attack(s) {unknown}; choose from {sorted(ATTACKS)}")
    shield = [*a.shield, *([("capacity", a.capacity)] if a.capacity is not None else [])]
    return CampaignConfig(
        attacks=attacks, models=a.models, pairs=a.pairs, seeds=a.seeds,
        seed_values=a.seed_values, base_seed=a.base_seed, max_cycles=a.max_cycles,
        landing_time=a.landing_time, env_overrides=tuple(a.env),
        shield_overrides=tuple(shield), latency=a.latency, loss=a.loss, jitter=a.jitter,
        max_age=a.max_age,
        jobs=a.jobs), a.out


def main(argv: Sequence[str] | None = None) -> int:
    """Run the campaign, print the summary, write the CSV and summary to ``--out``. Exit code
    1 when any episode had a contact, a crossing, an exception, a fallback QP (a hard row the
    backup should have met) or a loosened pair row."""
    config, out = parse_args(argv)
    start = time.perf_counter()
    rows = run_campaign(config)
    text = summary(rows)
    print(text)
    print(f"\n{len(rows)} episodes in {time.perf_counter() - start:.0f} s ({config.label()})")
    if out is not None:
        write_csv(rows, Path(out) / "attacks.csv")
        (Path(out) / "attacks_summary.md").write_text(text + "\n")
    failed = any(r.total_contacts or r.total_crossings or r.exception
                 or r.statuses.get("fallback", 0) or r.loosened for r in rows)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
