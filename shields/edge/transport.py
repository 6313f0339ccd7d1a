"""The Watcher as an edge service over Zenoh, and the agents' side of the link.

Two processes (or more machines), the paper's star:

- the **simulator** (:class:`EdgeClient`) plays the localization system: after every step it
  publishes each agent's pose on its own key; and it hosts every agent's filter client: one
  subscriber per agent's data key, each keeping the newest data of the episode;
- the **Watcher** (:func:`serve`, started in its own process by :func:`spawn_watcher` or
  ``aeroground edge watcher``) subscribes to the poses, runs the Watcher's selection
  (:meth:`shields.watcher.Watcher.select_data`) on a snapshot and publishes each agent's
  constraint data on its key (:mod:`shields.edge.schema`).

Clocks (:attr:`EdgeConfig.clock`):

- ``"lockstep"``: the Watcher computes when it holds every agent's pose of one step, and the
  simulator waits (up to ``timeout_s``) until every live client has that step's data before
  filtering the next: reproducible, and the same trajectories as the in-process shield;
- ``"realtime"``: the simulator steps every ``dt`` of wall time and never waits; the Watcher
  computes on the newest pose of every agent every ``dt`` (the snapshot's step is the oldest
  pose's, so the data's age counts from it). The shield's rows must then be robust to the data's
  age: :class:`shields.config.ShieldConfig` ``link`` must describe a late link (not ideal).

The simulator listens on ``endpoint`` and the Watcher connects to it, so a Watcher that dies
and restarts finds the simulator again. Faults (:class:`EdgeFaults`) are injected on the
agents' receiving side: drop, delay, duplicate.

Requires ``eclipse-zenoh`` (``pip install 'aeroground[edge]'``).
"""

from __future__ import annotations

import contextlib
import heapq
import json
import pickle
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from aeroground_env.config import EnvConfig
from aeroground_env.state import WorldState
from shields.config import ShieldConfig
from shields.constraints import ConstraintData
from shields.edge import schema

__all__ = ["CLOCKS", "EdgeClient", "EdgeConfig", "EdgeFaults", "EdgeStats", "serve",
           "spawn_watcher"]

Array = np.ndarray

CLOCKS = ("lockstep", "realtime")
RETRIES = 4
"""Lock-step: how many times a step's missing data is asked for again within ``timeout_s``."""
NEEDS_ZENOH = ("the edge transport needs eclipse-zenoh: pip install 'aeroground[edge]' "
               "(or pip install eclipse-zenoh)")


def _zenoh() -> Any:
    try:
        import zenoh
    except ImportError as exc:
        raise ImportError(NEEDS_ZENOH) from exc
    return zenoh


@dataclass(frozen=True)
class EdgeFaults:
    """Faults injected on the agents' receiving side of the data link (seeded)."""

    drop: float = 0.0
    """Probability that a data message is dropped."""
    delay_s: float = 0.0
    """Extra delay of every data message, s (added to what the network takes)."""
    jitter_s: float = 0.0
    """Extra delay drawn uniformly from 0..jitter_s per message (reorders messages)."""
    duplicate: float = 0.0
    """Probability that a data message is delivered a second time."""
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("drop", "duplicate"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and 0.0 <= value < 1.0):
                raise ValueError(f"EdgeFaults.{name} must be a probability in [0, 1), got "
                                 f"{value!r}")
        for name in ("delay_s", "jitter_s"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and 0.0 <= value < 60.0):
                raise ValueError(f"EdgeFaults.{name} must be in [0, 60) s, got {value!r}")

    @property
    def none(self) -> bool:
        return not (self.drop or self.delay_s or self.jitter_s or self.duplicate)


@dataclass(frozen=True)
class EdgeConfig:
    """Where and how the simulator and the Watcher service talk."""

    endpoint: str = "tcp/127.0.0.1:7447"
    """The Zenoh endpoint the simulator listens on and the Watcher connects to."""
    run: str = "default"
    """The session's name, the second chunk of every key (:func:`schema.keys`)."""
    clock: str = "lockstep"
    """"lockstep" or "realtime" (module docstring)."""
    timeout_s: float = 5.0
    """Lock-step: the longest the simulator waits for a step's data (then the agents go on
    with what they hold, older, and the watchdog counts it)."""
    start_timeout_s: float = 10.0
    """Any clock: the longest a reset waits for the episode's first data (every agent's)."""
    faults: EdgeFaults = field(default_factory=EdgeFaults)

    def __post_init__(self) -> None:
        if self.clock not in CLOCKS:
            raise ValueError(f"EdgeConfig.clock must be one of {CLOCKS}, got {self.clock!r}")
        if not isinstance(self.endpoint, str) or "/" not in self.endpoint:
            raise ValueError(f"EdgeConfig.endpoint must be a Zenoh locator such as "
                             f"'tcp/127.0.0.1:7447', got {self.endpoint!r}")
        for name in ("timeout_s", "start_timeout_s"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and 0.0 < value <= 600.0):
                raise ValueError(f"EdgeConfig.{name} must be in (0, 600] s, got {value!r}")
        schema.keys(self.run)

    def check_shield(self, shield: ShieldConfig) -> None:
        """Refuse a shield whose rows would trust late data: the real-time clock delivers data
        of any age, so ``shield.link`` must be a late link's (its age-robust rows and watchdog)."""
        if self.clock == "realtime" and shield.link.ideal:
            raise ValueError("EdgeConfig(clock='realtime') delivers late data: ShieldConfig.link "
                             "must describe a late link (e.g. LinkConfig(latency=2)) so that "
                             "the rows are robust to the data's age")


def session(endpoint: str, listen: bool) -> Any:
    """A Zenoh peer session that listens on (simulator) or connects to (Watcher) ``endpoint``,
    without multicast scouting."""
    zenoh = _zenoh()
    conf = zenoh.Config()
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints" if listen else "connect/endpoints",
                      json.dumps([endpoint]))
    if not listen:  # keep trying: the simulator may start later, or restart
        conf.insert_json5("connect/timeout_ms", "-1")
        conf.insert_json5("connect/exit_on_failure", "false")
    return zenoh.open(conf)


@dataclass
class EdgeStats:
    """The simulator side's counters since the client started: messages and payload bytes
    each way, data messages dropped, duplicated or discarded on arrival (not newer than the
    held data), the lock-step waits that timed out and the poses sent again, round trips (s,
    publish of a step's poses to its last data message) and the Watcher's CPU per snapshot
    (us), one per step."""

    poses_sent: int = 0
    pose_bytes: int = 0
    data_received: int = 0
    data_bytes: int = 0
    dropped: int = 0
    duplicated: int = 0
    discarded: int = 0
    timeouts: int = 0
    retries: int = 0
    round_trips: list[float] = field(default_factory=list)
    watcher_us: list[int] = field(default_factory=list)
    arrivals: dict[tuple[int, int], float] = field(default_factory=dict)
    """(step, agent) -> s from the publish of the step's poses to the agent's first data of
    it (this episode's)."""
    published: list[int] = field(default_factory=list)
    """The steps whose poses were published (this episode)."""

    def trace(self, settle: int = 5) -> list[float | None]:
        """The measured delay of every agent's data of every published step but the last
        ``settle`` (still in flight), step by step in agent order, None where it never came:
        what :meth:`shields.link.LinkConfig.from_trace` replays."""
        agents = sorted({a for _, a in self.arrivals}) if self.arrivals else []
        n = max(agents) + 1 if agents else 0
        steps = self.published[:-settle] if settle else self.published
        return [self.arrivals.get((s, a)) for s in steps for a in range(n)]


class EdgeClient:
    """The simulator's side: the localization system's publishers and every agent's filter
    client (module docstring). Link-like: :meth:`reset`, :meth:`publish` (the poses of a
    state), :meth:`deliver` (the data each agent holds), :meth:`kill_agent`, :meth:`close`.

    Parameters
    ----------
    env_config : the scenario (N pairs, 2N agents).
    config : endpoint, session name, clock and faults.
    """

    def __init__(self, env_config: EnvConfig, config: EdgeConfig) -> None:
        self.config = config
        self.n_agents = 2 * env_config.n_pairs
        self._dt = env_config.dt
        self._next_tick = time.monotonic()
        self.keys = schema.keys(config.run)
        self.stats = EdgeStats()
        self._session = session(config.endpoint, listen=True)
        self._lock = threading.Condition()
        self._inbox: list[tuple[int, bytes]] = []
        self._fresh = np.zeros(self.n_agents, dtype=bool)  # newest-step data arrived
        self._alive = np.ones(self.n_agents, dtype=bool)
        self._episode = 0
        self._waiting_for = -1
        self._sent_at: dict[int, float] = {}
        self._last_at = 0.0
        self._rng = np.random.default_rng([config.faults.seed])
        self._delayed: list[tuple[float, int, int, bytes]] = []
        self._timer: threading.Thread | None = None
        self._closing = False
        self._poses: list[bytes] = []
        self.held: ConstraintData | None = None
        self.held_stamp = np.full(self.n_agents, -1, dtype=np.int64)
        self._pubs = [self._session.declare_publisher(self.keys["pose"] + str(i))
                      for i in range(self.n_agents)]
        self._subs: list[Any] = [self._session.declare_subscriber(
            self.keys["data"] + str(i), self._receiver(i)) for i in range(self.n_agents)]
        if not config.faults.none and (config.faults.delay_s or config.faults.jitter_s):
            self._timer = threading.Thread(target=self._release_delayed, daemon=True)
            self._timer.start()

    @property
    def session(self) -> Any:
        """The simulator's Zenoh session (it listens on the endpoint)."""
        return self._session

    # -- the agents' clients ------------------------------------------------------------------
    def _receiver(self, agent: int) -> Any:
        def on_sample(sample: Any) -> None:
            self._arrive(agent, sample.payload.to_bytes())
        return on_sample

    def _arrive(self, agent: int, message: bytes) -> None:
        faults = self.config.faults
        if faults.none:
            self._accept(agent, message)
            return
        with self._lock:
            draw = self._rng.random(2)
            jitter = float(self._rng.uniform(0.0, faults.jitter_s)) if faults.jitter_s else 0.0
        if draw[0] < faults.drop:
            with self._lock:
                self.stats.dropped += 1
            return
        copies = 2 if draw[1] < faults.duplicate else 1
        with self._lock:
            self.stats.duplicated += copies - 1
        for _ in range(copies):
            delay = faults.delay_s + jitter
            if delay > 0.0:
                with self._lock:
                    heapq.heappush(self._delayed, (time.monotonic() + delay, agent,
                                                   len(self._delayed), message))
            else:
                self._accept(agent, message)

    def _release_delayed(self) -> None:
        while not self._closing:
            now = time.monotonic()
            due = []
            with self._lock:
                while self._delayed and self._delayed[0][0] <= now:
                    due.append(heapq.heappop(self._delayed))
            for _, agent, _, message in due:
                self._accept(agent, message)
            time.sleep(0.001)

    def _accept(self, agent: int, message: bytes) -> None:
        """A data message reaches agent ``agent``'s client (after the fault injector)."""
        try:
            who, episode, stamp = schema.data_header(message)
        except ValueError:
            return  # not ours (the key space is shared): ignore
        with self._lock:
            self.stats.data_received += 1
            self.stats.data_bytes += len(message)
            if who != agent or episode != self._episode or not self._alive[agent]:
                self.stats.discarded += 1
                return
            self._inbox.append((agent, message))
            sent = self._sent_at.get(stamp)
            if sent is not None and (stamp, agent) not in self.stats.arrivals:
                self.stats.arrivals[stamp, agent] = time.perf_counter() - sent
            if stamp == self._waiting_for and not self._fresh[agent]:
                self._fresh[agent] = True
                self._last_at = time.perf_counter()
                if self._fresh[self._alive].all():
                    self._lock.notify_all()

    # -- the simulator's side -----------------------------------------------------------------
    def publish(self, state: WorldState) -> None:
        """The localization system: every agent's pose at ``state`` on its key."""
        messages = schema.encode_poses(state, self._episode)
        with self._lock:
            self._waiting_for = state.step
            self._fresh[:] = False
            self._sent_at[state.step] = time.perf_counter()
            self.stats.published.append(state.step)
            self._poses = messages
        self._put(range(self.n_agents))

    def _put(self, agents: Any) -> None:
        for i in agents:
            self._pubs[i].put(self._poses[i])
            self.stats.poses_sent += 1
            self.stats.pose_bytes += len(self._poses[i])

    def reset(self, state: WorldState) -> ConstraintData:
        """A new episode at ``state`` (its step 0): publish its poses and wait (up to
        ``start_timeout_s``, whatever the clock) until every live agent has data of it; raises
        ``TimeoutError`` naming the endpoint when no Watcher answers."""
        with self._lock:
            self._episode += 1
            self._inbox.clear()
            self.held, self.held_stamp[:] = None, -1
            self.stats.arrivals, self.stats.published = {}, []
        self.publish(state)
        held = self._gather(state.step, wait=True, timeout=self.config.start_timeout_s)
        self._next_tick = time.monotonic()
        if held is None or (self.held_stamp[self._alive] < state.step).any():
            raise TimeoutError(
                f"no data from a Watcher for {int((self.held_stamp < state.step).sum())} agents "
                f"within {self.config.start_timeout_s} s (endpoint {self.config.endpoint}, run "
                f"{self.config.run!r}): start one with 'aeroground edge watcher' or "
                f"shields.edge.spawn_watcher")
        return held

    def deliver(self, step: int) -> ConstraintData:
        """The data each agent holds at env step ``step`` (lock-step: first waiting, up to
        ``timeout_s``, for the data of the last poses published)."""
        if self.config.clock == "realtime":  # one step per dt of wall time
            self._next_tick += self._dt
            time.sleep(max(0.0, self._next_tick - time.monotonic()))
        held = self._gather(step, wait=self.config.clock == "lockstep")
        assert held is not None
        return held

    def _gather(self, step: int, wait: bool, timeout: float | None = None
                ) -> ConstraintData | None:
        timeout = self.config.timeout_s if timeout is None else timeout
        with self._lock:
            if wait:  # lost messages: the missing agents' poses again, up to 4 times (the
                # Watcher answers a pose it has already computed with its cached data)
                for attempt in range(RETRIES + 1):
                    done = self._lock.wait_for(lambda: bool(self._fresh[self._alive].all()),
                                               timeout=timeout / (RETRIES + 1))
                    if done or attempt == RETRIES:
                        break
                    missing = np.flatnonzero(self._alive & ~self._fresh).tolist()
                    self._lock.release()
                    try:
                        self._put(missing)
                        self.stats.retries += len(missing)
                    finally:
                        self._lock.acquire()
                if not done:
                    self.stats.timeouts += 1
                elif self._waiting_for in self._sent_at:
                    self.stats.round_trips.append(self._last_at
                                                  - self._sent_at[self._waiting_for])
            self._sent_at = {s: t for s, t in self._sent_at.items() if s >= step - 100}
            inbox, self._inbox = self._inbox, []
        if inbox:
            self._merge(inbox)
        return self.held

    def _merge(self, inbox: list[tuple[int, bytes]]) -> None:
        agents, watcher_us, new = schema.decode_data([m for _, m in inbox], self.n_agents)
        fresh = new.stamp[agents] > self.held_stamp[agents]
        self.stats.discarded += len(inbox) - int(np.count_nonzero(fresh))
        rows = agents[fresh]
        if len(watcher_us):
            self.stats.watcher_us.append(int(watcher_us.max()))
        if not len(rows):
            return
        if self.held is None or len(rows) == self.n_agents:
            self.held = new if len(rows) == self.n_agents else _with_rows_only(new, rows)
        else:
            self.held = self.held.take(rows, new)
        self.held_stamp[rows] = new.stamp[rows]

    def kill_agent(self, agent: int) -> None:
        """Agent ``agent``'s client dies: it receives nothing from now on (its data ages and its
        watchdog takes over); the others do not wait for it."""
        with self._lock:
            self._alive[agent] = False
            self._lock.notify_all()
        self._subs[agent].undeclare()

    def close(self) -> None:
        self._closing = True
        for sub, alive in zip(self._subs, self._alive.tolist(), strict=True):
            if alive:  # a killed client's is undeclared already
                sub.undeclare()
        self._session.close()


def _with_rows_only(data: ConstraintData, rows: Array) -> ConstraintData:
    """``data`` where only ``rows`` hold data: the first data of an episode when some agents'
    messages did not arrive (the rest hold nothing: no rows, stamp -1)."""
    stamp = np.full(len(data.stamp), -1, dtype=np.int64)
    stamp[rows] = data.stamp[rows]
    return ConstraintData(data.kind, data.other, data.point, data.vel, data.shared, data.count,
                          data.overflow, data.limit, stamp, data.speed_cap, data.escape)


# -- the Watcher's side -------------------------------------------------------------------------
def serve(env_config: EnvConfig, shield_config: ShieldConfig, config: EdgeConfig,
          stop: Any = None, ready: Any = None) -> None:
    """Run the Watcher service until ``stop`` (an Event) is set or the process is killed: the
    edge node of the module docstring. ``ready`` (an Event) is set once it is subscribed."""
    from shields.watcher import Watcher

    watcher = Watcher(env_config, shield_config)
    keys = schema.keys(config.run)
    n_agents = 2 * env_config.n_pairs
    zs = session(config.endpoint, listen=False)
    pubs = [zs.declare_publisher(keys["data"] + str(i)) for i in range(n_agents)]
    lock = threading.Condition()
    poses: dict[int, bytes] = {}
    sent: list[Any] = [(-1, -1), []]  # the last snapshot's (episode, step) and its messages
    latest: dict[int, tuple[int, int]] = {}  # agent -> (episode, step)
    episode = [0]

    def on_pose(sample: Any) -> None:
        message = sample.payload.to_bytes()
        try:
            agent, n_pairs, ep, step = schema.pose_header(message)
        except ValueError:
            return
        if n_pairs != env_config.n_pairs or agent >= n_agents:
            return
        with lock:
            if ep > episode[0]:
                episode[0] = ep
                poses.clear()
                latest.clear()
            if (ep, step) == sent[0]:  # asked again: its data was lost on the way
                pubs[agent].put(sent[1][agent])
                return
            if ep < episode[0] or (agent in latest and latest[agent] >= (ep, step)):
                return
            poses[agent], latest[agent] = message, (ep, step)
            lock.notify_all()

    sub = zs.declare_subscriber(keys["poses"], on_pose)
    if ready is not None:
        ready.set()
    done = [(-1, -1)]  # the (episode, step) of the last snapshot computed

    def one_new_step() -> bool:  # lock-step: every agent's pose of one step not yet computed
        steps = set(latest.values())
        return len(poses) == n_agents and len(steps) == 1 and steps != {done[0]}

    period = env_config.dt
    next_tick = time.monotonic()
    try:
        while stop is None or not stop.is_set():
            if config.clock == "realtime":
                next_tick += period
                time.sleep(max(0.0, next_tick - time.monotonic()))
            with lock:
                if config.clock == "lockstep":
                    ready_now = lock.wait_for(one_new_step, timeout=0.1)
                else:  # the newest pose of every agent, when one of them is new
                    ready_now = len(poses) == n_agents and min(latest.values()) != done[0]
                snapshot = list(poses.values()) if ready_now else None
                ep = episode[0]
                key = min(latest.values()) if ready_now else done[0]
            if snapshot is None:
                continue
            cpu = time.process_time()
            state = schema.decode_poses(snapshot, env_config.platform_height)
            data = watcher.select_data(state)
            used = int((time.process_time() - cpu) * 1e6)
            messages = schema.encode_data(data, ep, used)
            for pub, message in zip(pubs, messages, strict=True):
                pub.put(message)
            with lock:
                done[0] = key
                if len(set(latest.values())) == 1:  # one step's: answer repeats of it
                    sent[0], sent[1] = key, messages
    finally:
        sub.undeclare()
        zs.close()


def spawn_watcher(env_config: EnvConfig, shield_config: ShieldConfig, config: EdgeConfig,
                  timeout_s: float = 60.0) -> subprocess.Popen:
    """Start the Watcher service in its own process (``python -m shields.edge``, the configs
    handed over on its stdin) and return it once it is subscribed; ``kill()`` it to simulate
    the edge node failing, ``terminate()`` to stop it."""
    proc = subprocess.Popen([sys.executable, "-m", "shields.edge"], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE)
    assert proc.stdin is not None and proc.stdout is not None
    proc.stdin.write(pickle.dumps((env_config, shield_config, config)))
    proc.stdin.close()
    ready = threading.Event()

    def wait_ready() -> None:
        line = proc.stdout.readline()  # type: ignore[union-attr]
        if line.strip() == b"ready":
            ready.set()

    threading.Thread(target=wait_ready, daemon=True).start()
    if not ready.wait(timeout_s):
        proc.kill()
        raise TimeoutError(f"the Watcher process did not start within {timeout_s} s "
                           f"(exit status {proc.poll()})")
    return proc


def main() -> None:
    """``python -m shields.edge``: read (EnvConfig, ShieldConfig, EdgeConfig) pickled on stdin,
    say "ready" on stdout once subscribed, serve until killed or interrupted."""
    env_config, shield_config, config = pickle.loads(sys.stdin.buffer.read())

    class _Ready:
        def set(self) -> None:
            print("ready", flush=True)

    with contextlib.suppress(KeyboardInterrupt):
        serve(env_config, shield_config, config, ready=_Ready())
