"""Record the steps of a checkout, and compare two recordings: the proof that a refactor left
behaviour unchanged (observations, rewards, dones and every info value).

    python benchmarks/recorded_steps.py record ROOT OUT.pkl
    python benchmarks/recorded_steps.py compare OLD.pkl NEW.pkl

``record`` runs the code of the checkout ROOT (e.g. a ``git worktree`` of the previous commit):
16 shielded parallel-env episodes (both UAV models, ideal and lossy links, the nominal
controller, an adversary and two attacks), 4 vector-env runs (batched and per-copy, through
dockings, time limits and auto-resets) and the two training vector envs (their infos on the
training records and SB3's keys: :data:`TRAINING_KEYS`). ``compare`` checks
that every value of OLD is in NEW and equal (NEW may add keys: it counts them); exit status 1
on the first differences, which it prints.
"""

from __future__ import annotations

import os
import pickle
import sys
from collections.abc import Mapping
from typing import Any

import numpy as np

# the shield's default QP backend "auto" may stand for "compiled" (numba's cache permitting),
# which agrees with "fast" to about 1e-10: recordings compare the reference, as before "auto"
os.environ.setdefault("AEROGROUND_QP_AUTO", "fast")


def _plain(x: Any) -> Any:
    if isinstance(x, Mapping):
        return {k: _plain(x[k]) for k in list(x.keys())}
    if isinstance(x, np.ndarray):
        return ("array", x.tolist())
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    return x.item() if isinstance(x, np.generic) else x


TRAINING_KEYS = ("team", "team_episode", "TimeLimit.truncated", "terminal_observation",
                 "final_info")
"""What a training info is compared on: the records and SB3's keys (the per-agent keys are the
training env's detail level, ``infos="none"`` now)."""


def _training_info(info: Mapping[str, Any]) -> dict[str, Any]:
    out = {k: v for k, v in info.items() if k in TRAINING_KEYS}
    if "final_info" in out:
        out["final_info"] = _training_info(out["final_info"])
    return out


def record(root: str, out: str) -> None:
    sys.path.insert(0, root)
    import aeroground_env
    from agents import AdversarialPolicy, NominalPolicy
    from agents.attacks import make_attack
    from shields import CBFShield, ShieldConfig
    from shields.link import LinkConfig
    from train.ppo_config import TrainConfig
    from train.training_env import training_vec_env

    runs: dict[str, list] = {}
    late = LinkConfig(latency=5, loss=0.3, jitter=1)
    for model in ("kinematic", "dynamic"):
        for link in ("ideal", "late"):
            for name in ("nominal", "adversarial", "side_push_pre", "converge_ceiling"):
                shield = ShieldConfig() if link == "ideal" else ShieldConfig(link=late)
                env = CBFShield(aeroground_env.parallel_env(n_pairs=4, uav_model=model,
                                                            max_cycles=120), shield)
                options = None
                if name == "nominal":
                    policy = NominalPolicy(env)
                elif name == "adversarial":
                    policy = AdversarialPolicy()
                else:
                    policy = make_attack(name, env, seed=3)
                    options = policy.reset_options
                obs, infos = env.reset(seed=4, options=options)
                steps = [_plain(infos)]
                while env.agents:
                    obs, *rest = env.step(policy.act(obs))
                    steps.append(_plain((obs, *rest)))
                runs[f"parallel_{model}_{link}_{name}"] = steps
        for kind in ("batched", "per_copy"):
            shield = ShieldConfig() if kind == "batched" else ShieldConfig(
                link=LinkConfig(latency=2, loss=0.2))
            venv = aeroground_env.vector_env(3, shield=shield, seed=0, n_pairs=2,
                                             uav_model=model, max_cycles=40, landing_time=0.5)
            rng = np.random.default_rng(1)
            steps = [_plain(venv.reset()), _plain(venv.reset_infos)]
            for t in range(130):
                actions = rng.uniform(-1, 1, (venv.num_envs, 3)).astype(np.float32)
                actions *= 0.1 if t % 2 == 0 else 1.0
                steps.append(_plain((*venv.step(actions), venv.reset_infos)))
            runs[f"vector_{model}_{kind}"] = steps
    for backend in ("batched", "per_copy"):
        venv = training_vec_env(TrainConfig(pairs=2, n_envs=3, vec_backend=backend,
                                            max_cycles=40), seed=5)
        rng = np.random.default_rng(2)
        steps = [_plain(venv.reset())]
        for _ in range(100):
            obs, rewards, dones, infos = venv.step(rng.uniform(-1, 1, (venv.num_envs, 3))
                                                   .astype(np.float32))
            steps.append(_plain((obs, rewards, dones, [_training_info(i) for i in infos])))
        runs[f"train_{backend}"] = steps
    with open(out, "wb") as fh:
        pickle.dump(runs, fh)
    print(f"recorded {len(runs)} runs of {root} in {out}")


def compare(old_path: str, new_path: str) -> int:
    with open(old_path, "rb") as fh:
        old = pickle.load(fh)
    with open(new_path, "rb") as fh:
        new = pickle.load(fh)
    tally = {"values": 0, "dicts_with_new_keys": 0}
    differences: list[str] = []

    def walk(a: Any, b: Any, where: str) -> None:
        if isinstance(a, dict):
            if not isinstance(b, dict):
                differences.append(f"{where}: {type(b).__name__}, was a dict")
                return
            for key in a:
                if key not in b:
                    differences.append(f"{where}: key {key!r} missing")
                else:
                    walk(a[key], b[key], f"{where}[{key!r}]")
            tally["dicts_with_new_keys"] += bool(set(b) - set(a))
            return
        if isinstance(a, tuple) and a[:1] == ("array",):
            a = a[1]
        if isinstance(b, tuple) and b[:1] == ("array",):
            b = b[1]
        if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
            for k, (x, y) in enumerate(zip(a, b, strict=True)):
                walk(x, y, f"{where}[{k}]")
            return
        tally["values"] += 1
        same = a == b or (isinstance(a, float) and isinstance(b, float) and a != a and b != b)
        if not same:
            differences.append(f"{where}: {a!r} -> {b!r}")

    for name in old:
        if name not in new:
            differences.append(f"run {name} missing")
            continue
        walk(old[name], new[name], name)
    print(f"{tally['values']} values compared, {len(differences)} differ; "
          f"{tally['dicts_with_new_keys']} dicts have new keys")
    for line in differences[:20]:
        print("  " + line)
    return 1 if differences else 0


if __name__ == "__main__":
    command, *paths = sys.argv[1:]
    if command == "record":
        record(*paths)
    elif command == "compare":
        sys.exit(compare(*paths))
    else:
        sys.exit(f"unknown command {command!r}: record ROOT OUT.pkl | compare OLD.pkl NEW.pkl")
