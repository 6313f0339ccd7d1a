"""How often the nominal controller lands on late, lossy links, with the shield on.

    python benchmarks/late_liveness.py [--root ROOT] [--models M,..] [--pairs N,..]
        [--links LAT/LOSS,..] [--seeds S] [--landing-time T] [--max-cycles C] [--jobs J]

The EDGE issue's liveness grid by default: both UAV models, N = 4 and 10, links (latency in
steps / loss) 10 / 0.7, 10 / 0.9 and 20 / 0.5 with 1 step of jitter, 20 seeds, the EnvConfig
defaults (landing signal at 15 s, 800 steps) and the shield's defaults (its watchdog age and
capacity for the link). ROOT: the checkout whose code runs (default: this one), e.g. a ``git
worktree`` of an older commit to compare with. Prints one line per cell: UAVs landed, body
contacts judged from geometry (``train.attacks.geometric_contacts``, not the env's counters),
the watchdog's share of agent-steps, and the UGVs' mean task tracking error (what their
yielding to the UAVs costs them).
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

Episode = tuple[str, str, int, int, float, int, float | None, int | None]
Result = tuple[Episode, int, int, float, float]


def _episode(task: Episode) -> Result:
    """(task, UAVs landed, body contacts, watchdog share, UGVs' mean tracking error in m) of
    one episode."""
    root, model, n, latency, loss, seed, landing_time, max_cycles = task
    sys.path.insert(0, root)
    import aeroground_env
    from agents import NominalPolicy
    from shields import CBFShield, ShieldConfig
    from shields.link import LinkConfig
    from train.attacks import geometric_contacts

    env_kw: dict[str, Any] = {"n_pairs": n, "uav_model": model}
    if landing_time is not None:
        env_kw["landing_time"] = landing_time
    if max_cycles is not None:
        env_kw["max_cycles"] = max_cycles
    link = LinkConfig(latency=latency, loss=loss, jitter=1 if latency else 0)
    env = CBFShield(aeroground_env.parallel_env(**env_kw), ShieldConfig(link=link))
    policy = NominalPolicy(env)
    obs, _ = env.reset(seed=seed)
    contacts = watched = steps = 0
    tracking = []
    while env.agents:
        obs, _, _, _, infos = env.step(policy.act(obs))
        tracking += [i["tracking_error"] for a, i in infos.items() if a.startswith("ugv")]
        found = geometric_contacts(env.unwrapped.world_state(), env.unwrapped.config)
        contacts += sum(int(np.count_nonzero(v)) for v in found.values())
        watched += int(np.count_nonzero(env.last_report.result.watchdog))
        steps += 1
    landed = int(env.unwrapped.world_state().landed.sum())
    return task, landed, contacts, watched / max(1, steps * 2 * n), float(np.mean(tracking))


def main(argv: Sequence[str]) -> None:
    p = argparse.ArgumentParser(prog="python benchmarks/late_liveness.py", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--root", default=str(Path(__file__).resolve().parents[1]))
    p.add_argument("--models", default="kinematic,dynamic")
    p.add_argument("--pairs", default="4,10")
    p.add_argument("--links", default="10/0.7,10/0.9,20/0.5", help="LAT/LOSS,...")
    p.add_argument("--seeds", type=int, default=20)
    p.add_argument("--landing-time", type=float, default=None, help="s (default: EnvConfig's)")
    p.add_argument("--max-cycles", type=int, default=None, help="(default: EnvConfig's)")
    p.add_argument("--jobs", type=int, default=2)
    a = p.parse_args(argv)
    links = [(int(lat), float(loss)) for lat, loss in (c.split("/") for c in a.links.split(","))]
    cells = [(model, int(n), lat, loss) for model in a.models.split(",")
             for n in a.pairs.split(",") for lat, loss in links]
    tasks = [(a.root, model, n, lat, loss, seed, a.landing_time, a.max_cycles)
             for model, n, lat, loss in cells for seed in range(a.seeds)]
    with mp.Pool(a.jobs) as pool:
        results = pool.map(_episode, tasks, chunksize=1)
    total = [0, 0, 0]
    for model, n, lat, loss in cells:
        mine = [r for r in results if r[0][1:5] == (model, n, lat, loss)]
        landed = sum(r[1] for r in mine)
        contacts = sum(r[2] for r in mine)
        watchdog = float(np.mean([r[3] for r in mine]))
        tracking = float(np.mean([r[4] for r in mine]))
        total = [total[0] + landed, total[1] + n * len(mine), total[2] + contacts]
        print(f"{model} N {n} latency {lat} loss {loss}: landed {landed} / {n * len(mine)} "
              f"({100.0 * landed / (n * len(mine)):.0f} %), body contacts {contacts}, "
              f"watchdog {100.0 * watchdog:.1f} % of agent-steps, UGV tracking error "
              f"{tracking:.3f} m", flush=True)
    print(f"landed {total[0]} / {total[1]}, body contacts {total[2]}")


if __name__ == "__main__":
    main(sys.argv[1:])
