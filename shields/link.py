"""The network between the Watcher (edge node) and the agents' onboard filters.

Every ``period`` control steps the Watcher sends each agent its constraint data
(:class:`~shields.constraints.ConstraintData`), stamped with a sequence number and the snapshot's
step. Each message is delayed by ``latency`` plus a uniform random ``0..jitter`` steps (so
messages can overtake each other), lost with probability ``loss`` and delivered a second time
with probability ``duplicate``. An agent keeps the freshest message it has received: one whose
sequence number is not newer than the held one (stale, reordered or duplicated) is discarded.
The filter then uses that data with its own current state, and knows its age in steps.

All randomness comes from a generator seeded by ``LinkConfig.seed`` and the episode's seed.
The ideal link (the default) delivers every step's data at once and is bypassed entirely.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

Array = np.ndarray

WATCHDOG_SLACK = 20
"""Steps past a link's design age (its delay when nothing is lost) that its data may reach
before the watchdog takes over, when ``LinkConfig.max_age`` is None: 1 s at the default step."""


@dataclass(frozen=True)
class LinkConfig:
    """A seeded model of the Watcher-to-agent link (steps are control steps of the env)."""

    period: int = 1
    """The Watcher sends new data every this many steps."""
    latency: int = 0
    """Delay of every message, steps."""
    jitter: int = 0
    """Extra delay drawn uniformly from 0..jitter steps per message (reorders messages)."""
    loss: float = 0.0
    """Probability that a message is lost."""
    duplicate: float = 0.0
    """Probability that a message arrives a second time (with its own delay)."""
    age_margin: bool = True
    """Inflate each neighbour's safety radius by its worst speed times the data's age. False
    switches the pair rows' guarantee off on a late link (UAV-UAV centres came 7 mm apart at
    latency 5): refused unless ``unsafe_without_age_margin`` is also set."""
    max_age: int | None = None
    """Watchdog: data older than this many steps replaces the policy's command by the safe
    behaviour (UAV: climb to the safe altitude, no horizontal motion; UGV: stop), still filtered
    with the freshest data. None (the default): :data:`WATCHDOG_SLACK` steps past the link's
    :attr:`design_age`, i.e. 1 s of lost messages in a row on top of the link's own delay
    (:attr:`watchdog_age`). The rows hold for any value (the Watcher's activation distances
    and speed caps cover the data's whole lifetime)."""
    seed: int = 0
    """Seed of the link's randomness, combined with the episode's seed."""
    trace: tuple[int, ...] = ()
    """A measured trace to replay instead of the random draws (:meth:`from_trace`): each
    message's delay in steps in turn (cycling), -1 for a lost one. Replaces ``latency``,
    ``jitter`` and ``loss`` (which must then be 0)."""
    unsafe_without_age_margin: bool = False
    """The explicit opt-in that ``age_margin=False`` needs: pair rows then trust stale data as
    if it were fresh, and nothing keeps agents apart on a late or lossy link (for studies of
    what the margin buys, never for a safety claim)."""

    def __post_init__(self) -> None:
        if not self.age_margin and not self.unsafe_without_age_margin:
            raise ValueError(
                "link.age_margin=False drops the pair rows' guarantee on a late link (stale "
                "data is used as if fresh): pass link.unsafe_without_age_margin=True to run it "
                "anyway"
            )
        for name, minimum in (("period", 1), ("latency", 0), ("jitter", 0), ("max_age", 0),
                              ("seed", 0)):
            value = getattr(self, name)
            if name == "max_age" and value is None:
                continue
            if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
                raise ValueError(f"link.{name} must be an integer >= {minimum}, got {value!r}")
        for name in ("loss", "duplicate"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value)
                    and 0.0 <= value < 1.0):
                raise ValueError(f"link.{name} must be a probability in [0, 1), got {value!r}")
        if self.trace:
            if not isinstance(self.trace, tuple) or any(
                    isinstance(d, bool) or not isinstance(d, int) or d < -1 for d in self.trace):
                raise ValueError("link.trace must be a tuple of delays in steps (int >= 0, or "
                                 "-1 for a lost message)")
            if all(d < 0 for d in self.trace):
                raise ValueError("link.trace loses every message: nothing would arrive")
            if self.latency or self.jitter or self.loss:
                raise ValueError("link.trace replaces latency, jitter and loss: leave them 0")

    @classmethod
    def from_trace(cls, delays_s: Sequence[float | None], dt: float, **fields: Any
                   ) -> LinkConfig:
        """A link that replays measured message delays ``delays_s`` (s, in order; None or NaN:
        lost), e.g. a real transport's (``shields.edge.EdgeStats.trace``) on a control step of
        ``dt`` s: a message taken at one step arrives ``ceil(delay / dt)`` steps later (the next
        step's filter at the earliest, as on a real clock). ``fields``: the other fields."""
        if not (isinstance(dt, (int, float)) and dt > 0):
            raise ValueError(f"from_trace needs dt > 0, got {dt!r}")
        steps = []
        for d in delays_s:
            if d is None or not math.isfinite(d):
                steps.append(-1)
            elif d < 0:
                raise ValueError(f"a measured delay cannot be negative, got {d!r}")
            else:
                steps.append(max(1, math.ceil(d / dt - 1e-9)))
        return cls(trace=tuple(steps), **fields)

    @property
    def ideal(self) -> bool:
        """Every step's data arrives at once: the shield skips the link."""
        return (self.period == 1 and self.latency == 0 and self.jitter == 0
                and self.loss == 0.0 and self.duplicate == 0.0 and not self.trace)

    @property
    def watchdog_age(self) -> int:
        """The watchdog's age in steps: ``max_age``, or :data:`WATCHDOG_SLACK` past the
        :attr:`design_age` when it is None."""
        return self.design_age + WATCHDOG_SLACK if self.max_age is None else self.max_age

    @property
    def design_age(self) -> int:
        """The largest age of data (steps) when no message is lost (0 on the ideal link); the
        default :attr:`watchdog_age` counts from it. (The Watcher's proximity bound covers data
        up to the watchdog's age, lost messages included.)"""
        if self.trace:
            return self.period - 1 + max(self.trace)
        return self.period - 1 + self.latency + self.jitter


@dataclass
class LinkStats:
    """Counters since reset: messages sent, lost, delivered, and discarded on arrival because
    not newer than the held one (stale, reordered or duplicated)."""

    sent: int = 0
    lost: int = 0
    delivered: int = 0
    discarded: int = 0


@dataclass
class Link:
    """State of the link for one episode. Payloads are any objects with a per-agent ``take``.

    ``send(payload, step)`` queues one message per agent; ``deliver(step)`` hands the agents
    what has arrived and returns the held payload and each agent's sequence number.
    """

    config: LinkConfig
    n_agents: int
    rng: np.random.Generator = field(init=False)
    stats: LinkStats = field(default_factory=LinkStats)

    def __post_init__(self) -> None:
        self.rng = np.random.default_rng([self.config.seed])
        self._trace_at = 0

    def reset(self, payload: object, seed: int | None) -> None:
        """Start an episode with every agent holding ``payload`` (sequence 0). A seed restarts
        the link's randomness from (LinkConfig.seed, seed); without one it goes on."""
        if seed is not None:
            self.rng = np.random.default_rng([self.config.seed, int(seed)])
        self.stats = LinkStats()
        self.held = payload
        self._trace_at = 0
        self.held_seq = np.zeros(self.n_agents, dtype=np.int64)
        self._seq = 0
        self._payloads: dict[int, object] = {}
        self._agent = np.zeros(0, dtype=np.int64)
        self._msg_seq = np.zeros(0, dtype=np.int64)
        self._arrival = np.zeros(0, dtype=np.int64)

    def due(self, step: int) -> bool:
        """Whether the Watcher sends at this step."""
        return step % self.config.period == 0

    def send(self, payload: object, step: int) -> None:
        """Queue ``payload`` for every agent (some copies lost, some duplicated)."""
        self._seq += 1
        agent, delay, lost = self.draw_fate()
        self.stats.sent += self.n_agents
        self.stats.lost += lost
        self._payloads[self._seq] = payload
        self._agent = np.concatenate([self._agent, agent])
        self._msg_seq = np.concatenate([self._msg_seq, np.full(len(agent), self._seq)])
        self._arrival = np.concatenate([self._arrival, step + delay])

    def draw_fate(self) -> tuple[Array, Array, int]:
        """What happens to one update's messages: the receiving agent of every copy that
        survives (duplicates included), its delay in steps, and how many originals were lost.
        (Tests replace this to script drops, delays, duplicates and reordering.)"""
        cfg = self.config
        agents = np.arange(self.n_agents)
        agent = np.concatenate([agents, agents[self.rng.random(self.n_agents) < cfg.duplicate]])
        if cfg.trace:  # the measured delays in turn
            trace = np.asarray(cfg.trace)
            delay = trace[(self._trace_at + np.arange(len(agent))) % len(trace)]
            self._trace_at += len(agent)
            kept = delay >= 0
            lost = int(np.count_nonzero(~kept[: self.n_agents]))
            return agent[kept], delay[kept], lost
        kept = self.rng.random(len(agent)) >= cfg.loss
        lost = int(np.count_nonzero(~kept[: self.n_agents]))
        agent = agent[kept]
        delay = cfg.latency + self.rng.integers(0, cfg.jitter + 1, len(agent))
        return agent, delay, lost

    def deliver(self, step: int) -> tuple[object, Array]:
        """Messages due by ``step`` arrive; returns (held payload, held sequence numbers)."""
        due = self._arrival <= step
        if due.any():
            agent, seq = self._agent[due], self._msg_seq[due]
            self._agent, self._msg_seq = self._agent[~due], self._msg_seq[~due]
            self._arrival = self._arrival[~due]
            # the newest arrival per agent; older or repeated ones are discarded
            best = np.zeros(self.n_agents, dtype=np.int64)
            np.maximum.at(best, agent, seq)
            fresh = best > self.held_seq
            self.stats.delivered += len(agent)
            self.stats.discarded += len(agent) - int(np.count_nonzero(fresh))
            for s in np.unique(best[fresh]):
                rows = np.flatnonzero(fresh & (best == s))
                self.held = self.held.take(rows, self._payloads[int(s)])  # type: ignore[attr-defined]
            self.held_seq = np.where(fresh, best, self.held_seq)
        live = set(np.unique(self._msg_seq).tolist())
        self._payloads = {s: p for s, p in self._payloads.items() if s in live}
        return self.held, self.held_seq
