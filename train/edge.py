"""``aeroground edge``: the Watcher as an edge service over Zenoh (:mod:`shields.edge`).

    aeroground edge watcher --pairs 4            # the service, in the foreground (edge node)
    aeroground edge run --pairs 4 --clock lockstep   # episodes through a Watcher process
    aeroground edge bench --pairs 10,100,1000    # the star against a fully connected exchange

``run`` starts a Watcher process itself unless ``--external`` (then one started with
``aeroground edge watcher`` on the same ``--endpoint`` and ``--run-name`` answers). ``bench``
measures, on localhost and in one run per N: the round trip from publishing a step's poses to
the last agent's data (median, p99), the payload and the loopback (wire) bytes per agent-step,
the Watcher's CPU per step (its whole process, and the selection alone), then one round of a
fully connected exchange (every agent's pose to every other agent, 2N(2N - 1) messages) for
the same N; at large N the round is timed on a sample of the senders and scaled (said so).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["add_parser", "edge_command", "measure", "mesh_round"]


def add_parser(sub: Any) -> None:
    """The ``edge`` command of the CLI."""
    from aeroground_env.config import UAV_MODELS
    from shields.edge.transport import CLOCKS
    from train.world_options import int_list, positive_int

    edge = sub.add_parser("edge", help="the Watcher as an edge service over Zenoh",
                          description="The Watcher as an edge service over Zenoh: serve it, "
                          "run episodes through it, or measure the transport.")
    edge.add_argument("action", choices=("watcher", "run", "bench"),
                      help="watcher: serve (the edge node); run: episodes through a Watcher "
                      "process; bench: latency, bytes and CPU against a fully connected "
                      "exchange")
    edge.add_argument("--pairs", type=int_list, default=None,
                      help="N (bench: a list; default 4, bench 10,100,1000)")
    edge.add_argument("--model", choices=UAV_MODELS, default="dynamic", help="UAV model")
    edge.add_argument("--endpoint", default="tcp/127.0.0.1:7447",
                      help="Zenoh locator the simulator listens on and the Watcher connects to")
    edge.add_argument("--run-name", default="default", help="the session's key chunk")
    edge.add_argument("--clock", choices=CLOCKS, default="lockstep",
                      help="lockstep (reproducible, the in-process trajectories) or realtime "
                      "(needs --late)")
    edge.add_argument("--late", type=int, default=None, metavar="STEPS",
                      help="rows robust to late data, as for a link of this latency (needed "
                      "by --clock realtime; the watchdog past --max-age)")
    edge.add_argument("--max-age", type=positive_int, default=None,
                      help="watchdog: data older than this many steps means the safe "
                      "behaviour (with --late; default: LinkConfig's, 20 past the link's "
                      "design age)")
    edge.add_argument("--timeout", type=float, default=5.0,
                      help="lock-step: the longest wait for a step's data, s")
    edge.add_argument("--episodes", type=positive_int, default=1, help="run: episodes")
    edge.add_argument("--seed", type=int, default=0, help="seed of the first episode")
    edge.add_argument("--external", action="store_true",
                      help="run: use a Watcher started elsewhere (aeroground edge watcher)")
    edge.add_argument("--steps", type=positive_int, default=40, help="bench: timed steps per N")
    edge.add_argument("--mesh-messages", type=positive_int, default=200_000,
                      help="bench: the most messages of the fully connected round actually "
                      "sent (a sample of the senders beyond, scaled)")
    edge.set_defaults(func=edge_command)


def _configs(args: argparse.Namespace, n_pairs: int) -> tuple[Any, Any, Any]:
    from aeroground_env.config import EnvConfig
    from shields.config import ShieldConfig
    from shields.edge import EdgeConfig
    from shields.link import LinkConfig

    env_config = EnvConfig(n_pairs=n_pairs, uav_model=args.model)
    link = LinkConfig() if args.late is None else LinkConfig(latency=args.late,
                                                             max_age=args.max_age)
    edge = EdgeConfig(endpoint=args.endpoint, run=args.run_name, clock=args.clock,
                      timeout_s=args.timeout)
    shield = ShieldConfig(link=link)
    edge.check_shield(shield)
    return env_config, shield, edge


def edge_command(args: argparse.Namespace) -> int:
    import importlib.util

    if importlib.util.find_spec("zenoh") is None:
        print("aeroground edge: error: needs eclipse-zenoh; pip install 'aeroground[edge]'",
              file=sys.stderr)
        return 2
    args.pairs = args.pairs or ((10, 100, 1000) if args.action == "bench" else (4,))
    if min(args.pairs) < 1:
        raise ValueError(f"--pairs must be positive, got {args.pairs}")
    if args.action == "watcher":
        from shields.edge import serve

        env_config, shield, edge = _configs(args, args.pairs[0])
        print(f"Watcher: {env_config.n_pairs} pairs, {edge.clock}, connecting to "
              f"{edge.endpoint} (run {edge.run!r}); Ctrl-C stops", flush=True)
        with contextlib.suppress(KeyboardInterrupt):
            serve(env_config, shield, edge)
        return 0
    if args.action == "run":
        return _run(args)
    rows = [measure(n, args) for n in args.pairs]
    print(table(rows))
    return 0


def _run(args: argparse.Namespace) -> int:
    import aeroground_env
    from agents import NominalPolicy
    from shields import CBFShield
    from shields.edge import spawn_watcher
    from train.attacks import geometric_contacts

    env_config, shield, edge = _configs(args, args.pairs[0])
    env = CBFShield(aeroground_env.parallel_env(config=env_config), shield, edge=edge)
    proc = None if args.external else spawn_watcher(env_config, shield, edge)
    try:
        policy = NominalPolicy(env)
        for episode in range(args.episodes):
            obs, _ = env.reset(seed=args.seed + episode)
            contacts = steps = watchdog = 0
            while env.agents:
                obs, _, _, _, infos = env.step(policy.act(obs))
                found = geometric_contacts(env.unwrapped.world_state(), env_config)
                contacts += sum(int(np.count_nonzero(v)) for v in found.values())
                watchdog += sum(bool(i["shield"]["watchdog"]) for i in infos.values())
                steps += 1
            landed = int(env.unwrapped.world_state().landed.sum())
            stats = env.edge.stats  # type: ignore[union-attr]
            rtt = np.asarray(stats.round_trips) * 1e3
            print(f"episode {episode} (seed {args.seed + episode}): {steps} steps, landed "
                  f"{landed}/{env_config.n_pairs}, body contacts {contacts}, watchdog "
                  f"agent-steps {watchdog}, round trip median "
                  f"{np.median(rtt) if len(rtt) else float('nan'):.2f} ms, timeouts "
                  f"{stats.timeouts}", flush=True)
    finally:
        env.close()
        if proc is not None:
            proc.kill()
    return 0


@dataclass(frozen=True)
class EdgeFigures:
    """One N of ``aeroground edge bench``: the star (poses up, data down, one key per agent)
    and one fully connected round."""

    n_pairs: int
    steps: int
    rtt_median_ms: float
    rtt_p99_ms: float
    payload_bytes_per_agent_step: float
    wire_bytes_per_agent_step: float
    watcher_cpu_ms_per_step: float
    selection_ms_per_step: float
    mesh_messages: int
    mesh_round_ms: float
    mesh_payload_bytes_per_agent_step: float
    mesh_sampled_senders: int


def _lo_bytes() -> int:
    """Bytes received on the loopback interface so far (0 where /proc/net/dev has none)."""
    try:
        with open("/proc/net/dev") as f:
            for line in f:
                name, _, rest = line.partition(":")
                if name.strip() == "lo":
                    return int(rest.split()[0])
    except OSError:
        pass
    return 0


def _cpu_seconds(pid: int) -> float:
    """User plus system CPU time of process ``pid``, s (its threads included)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rpartition(")")[2].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def measure(n_pairs: int, args: argparse.Namespace) -> EdgeFigures:
    """The figures of :class:`EdgeFigures` for one N (module docstring)."""
    import aeroground_env
    from agents import NominalPolicy
    from shields import CBFShield
    from shields.edge import spawn_watcher

    env_config, shield, edge = _configs(args, n_pairs)
    env = CBFShield(aeroground_env.parallel_env(config=env_config), shield, edge=edge)
    proc = spawn_watcher(env_config, shield, edge)
    try:
        policy = NominalPolicy(env)
        obs, _ = env.reset(seed=args.seed)
        for _ in range(3):  # warm-up
            obs, *_ = env.step(policy.act(obs))
        stats = env.edge.stats  # type: ignore[union-attr]
        before = (len(stats.round_trips), stats.pose_bytes + stats.data_bytes, _lo_bytes(),
                  _cpu_seconds(proc.pid), len(stats.watcher_us))
        for _ in range(args.steps):
            if not env.agents:
                obs, _ = env.reset(seed=args.seed + 1)
            obs, *_ = env.step(policy.act(obs))
        cpu = _cpu_seconds(proc.pid) - before[3]
        agent_steps = args.steps * 2 * n_pairs
        rtt = np.asarray(stats.round_trips[before[0]:]) * 1e3
        selection = np.asarray(stats.watcher_us[before[4]:]) / 1e3
        payload = (stats.pose_bytes + stats.data_bytes - before[1]) / agent_steps
        wire = (_lo_bytes() - before[2]) / agent_steps
        mesh = mesh_round(env.edge, 2 * n_pairs, edge, args.mesh_messages)  # type: ignore[arg-type]
    finally:
        env.close()
        proc.kill()
    return EdgeFigures(n_pairs, args.steps, float(np.median(rtt)), float(np.percentile(rtt, 99)),
                       payload, wire, 1e3 * cpu / args.steps, float(np.median(selection)), *mesh)


def mesh_round(client: Any, n_agents: int, edge: Any, budget: int) -> tuple[int, float, float,
                                                                             int]:
    """One round of the fully connected exchange: every agent's pose (120 bytes) to each of
    the other ``n_agents - 1`` agents on its own key, from the simulator's session to a second
    session over the endpoint. At most ``budget`` messages are sent: with more, a sample of
    the senders sends and the round's time is scaled to all of them. -> (messages of the
    full round, its time ms, payload bytes per agent-step, senders timed)."""
    import threading

    from shields.edge.schema import POSE
    from shields.edge.transport import session

    total = n_agents * (n_agents - 1)
    senders = n_agents if total <= budget else max(1, budget // (n_agents - 1))
    expected = senders * (n_agents - 1)
    receiver = session(edge.endpoint, listen=False)
    got = [0]
    done = threading.Event()
    lock = threading.Lock()
    base = f"aeroground/{edge.run}/mesh"

    def on_sample(sample: Any) -> None:
        with lock:
            got[0] += 1
            if got[0] == expected:
                done.set()

    sub = receiver.declare_subscriber(f"{base}/**", on_sample)
    time.sleep(0.5)  # the subscription reaches the sender's session
    payload = bytes(POSE.itemsize)
    put = client.session.put  # the simulator's session sends
    t0 = time.perf_counter()
    for i in range(senders):
        for j in range(n_agents):
            if j != i:
                put(f"{base}/{i}/{j}", payload)
    done.wait(600.0)
    seconds = (time.perf_counter() - t0) * n_agents / senders
    sub.undeclare()
    receiver.close()
    return total, 1e3 * seconds, float(2 * (n_agents - 1) * POSE.itemsize), senders


def table(rows: Sequence[EdgeFigures]) -> str:
    """The bench's table, one line per N."""
    head = ("N", "round trip ms (median, p99)", "B/agent-step (payload, wire)",
            "Watcher CPU ms/step (process, selection)", "full mesh: messages, ms/round, "
            "payload B/agent-step")
    lines = [" | ".join(head), " | ".join("---" for _ in head)]
    for r in rows:
        sampled = "" if r.mesh_sampled_senders == 2 * r.n_pairs else (
            f" (scaled from {r.mesh_sampled_senders} of {2 * r.n_pairs} senders)")
        lines.append(" | ".join([
            str(r.n_pairs), f"{r.rtt_median_ms:.2f}, {r.rtt_p99_ms:.2f}",
            f"{r.payload_bytes_per_agent_step:.0f}, {r.wire_bytes_per_agent_step:.0f}",
            f"{r.watcher_cpu_ms_per_step:.2f}, {r.selection_ms_per_step:.2f}",
            f"{r.mesh_messages}, {r.mesh_round_ms:.0f}{sampled}, "
            f"{r.mesh_payload_bytes_per_agent_step:.0f}"]))
    return "\n".join(lines)
