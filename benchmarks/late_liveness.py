"""How often the nominal controller lands the quadrotors on late links, with the shield on.

    python benchmarks/late_liveness.py [ROOT]

ROOT: the checkout whose code runs (default: this one), e.g. a ``git worktree`` of an older
commit to compare with. Links (latency / loss) 1 / 0, 2 / 0.3, 5 / 0.3; N = 4 and 10; seeds
0-2; 400 steps, landing signal at 1 s. Prints one line per cell: UAVs landed, and body contacts
judged from geometry (``train.attacks.geometric_contacts``).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np


def main(argv: list[str]) -> None:
    root = argv[0] if argv else str(Path(__file__).resolve().parents[1])
    sys.path.insert(0, root)
    import aeroground_env
    from agents import NominalPolicy
    from shields import CBFShield, ShieldConfig
    from shields.link import LinkConfig
    from train.attacks import geometric_contacts

    total = [0, 0]
    for latency, loss in ((1, 0.0), (2, 0.3), (5, 0.3)):
        for n in (4, 10):
            landed = contacts = 0
            for seed in range(3):
                env = CBFShield(aeroground_env.parallel_env(n_pairs=n, landing_time=1.0,
                                                            max_cycles=400),
                                ShieldConfig(link=LinkConfig(latency=latency, loss=loss)))
                policy = NominalPolicy(env)
                obs, _ = env.reset(seed=seed)
                while env.agents:
                    obs, *_ = env.step(policy.act(obs))
                    found = geometric_contacts(env.unwrapped.world_state(), env.unwrapped.config)
                    contacts += sum(int(np.count_nonzero(v)) for v in found.values())
                landed += int(env.unwrapped.world_state().landed.sum())
            total[0], total[1] = total[0] + landed, total[1] + 3 * n
            print(f"latency {latency} loss {loss} N {n}: landed {landed} / {3 * n}, body "
                  f"contacts {contacts}", flush=True)
    print(f"landed {total[0]} / {total[1]}")


if __name__ == "__main__":
    main(sys.argv[1:])
