"""Instructions per env step under valgrind: a speed A/B that the host's noise does not move.

    python benchmarks/instructions.py ROOT [LEVEL] [N] [MODEL]

ROOT: the checkout whose code is counted (e.g. a ``git worktree`` of an older commit). LEVEL:
``bare`` (the env alone) or a shield info level (``off``, ``summary``, ``full``; default
``summary``); N pairs (default 1000), MODEL (default ``kinematic``). Runs the nominal policy's
episode twice under ``valgrind --tool=callgrind`` (``PYTHONHASHSEED=0``), 2 and 8 steps after
3 warm-up steps, and prints one JSON line with the instructions per step (the difference over
6 steps: start-up and imports cancel). Needs valgrind (``apt install valgrind``); about a minute
per run at N = 1000. Instructions are not time (cache misses and the k-d tree's branches are
not counted alike), but two commits' counts differ only by what their code does. They count
NumPy's path: numba's on-disk cache does not load for valgrind's CPU, so the compiled kernels
(:mod:`aeroground_env.kernels`) are not chosen in the counted runs. The garbage
collector is off in the counted steps: its collections come wherever the allocation count
says, which moved a count by up to 2M between two commits with the same hot path.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

_CHILD = """
import gc
import sys
sys.path.insert(0, {root!r})
import aeroground_env
from agents import NominalPolicy
from shields import CBFShield, ShieldConfig
kw = dict(n_pairs={n}, uav_model={model!r}, landing_time=2.0, max_cycles=400)
env = aeroground_env.parallel_env(**kw)
if {level!r} != "bare":
    env = CBFShield(env, ShieldConfig(infos={level!r}))
policy = NominalPolicy(env)
obs, _ = env.reset(seed=0)
gc.disable()  # a collection comes wherever the allocation count says: +-2M between commits
for _ in range(3 + {steps}):
    obs, *_ = env.step(policy.act(obs))
"""


def count(root: str, level: str, n: int, model: str, steps: int) -> int:
    """Instructions of the whole child run (start-up, warm-up and ``steps`` steps)."""
    with tempfile.TemporaryDirectory() as tmp:
        script = Path(tmp) / "steps.py"
        script.write_text(_CHILD.format(root=root, level=level, n=n, model=model, steps=steps))
        run = subprocess.run(
            ["valgrind", "--tool=callgrind", f"--callgrind-out-file={tmp}/out",
             sys.executable, str(script)],
            capture_output=True, text=True, check=True,
            # one BLAS thread: the threads' spin-waits moved a count by 5M from run to run
            env={**os.environ, "PYTHONHASHSEED": "0", "OPENBLAS_NUM_THREADS": "1",
                 "OMP_NUM_THREADS": "1"})
    found = re.search(r"Collected : (\d+)", run.stderr)
    if found is None:
        raise RuntimeError(f"no instruction count in valgrind's output:\n{run.stderr[-2000:]}")
    return int(found.group(1))


def main(argv: list[str]) -> None:
    root = str(Path(argv[0]).resolve()) if argv else str(Path(__file__).resolve().parents[1])
    level = argv[1] if len(argv) > 1 else "summary"
    n = int(argv[2]) if len(argv) > 2 else 1000
    model = argv[3] if len(argv) > 3 else "kinematic"
    few, many = count(root, level, n, model, 2), count(root, level, n, model, 8)
    print(json.dumps({"root": root, "level": level, "pairs": n, "model": model,
                      "instructions_per_step": (many - few) / 6}))


if __name__ == "__main__":
    main(sys.argv[1:])
