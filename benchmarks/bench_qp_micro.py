"""Micro-benchmark of the shield QP backends (not a test).

Builds CBF-like batches -- ``m`` neighbour rows per agent, most of them far away and
redundant, about 10 % of agents with one to three close neighbours that their nominal
control violates, about 1 % with a coincident neighbour (infeasible, relaxed) -- and prints
microseconds per agent for the ``fast`` backend on the whole batch and for the ``clarabel``
and ``cvxpy`` backends on a sample of agents.

Then ``fast`` and ``compiled`` side by side on recorded problems: the batched QPs
(``CBFShield.qp_problem``, UAVs and UGVs in one batch, 2 N agents) of a shielded run of the
nominal policy at N pairs, both UAV models (five problems each); the smallest time of
``--repeat`` calls per problem, averaged over the problems, in microseconds per agent, and
fast / compiled ("moved": agents per problem whose control the filter changed).

Run ``python benchmarks/bench_qp_micro.py [--n 3] [--m 16] [--sample 40] [--pairs 100 1000]
[--recorded-only]``.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np

from shields.qp import NEEDS_NUMBA, QPProblem, QPSolution, Status, solve

SAFE_RADIUS = 0.5
GAMMA = 1.0


def cbf_batch(
    rng: np.random.Generator,
    B: int,
    n: int,
    m: int,
    intervened: float = 0.1,
    infeasible: float = 0.01,
) -> QPProblem:
    """Batch of ``B`` agents with distance-CBF rows ``2 d e . u + gamma (d^2 - r^2) >= 0``.

    Parameters
    ----------
    rng : np.random.Generator
    B, n, m : int
        Agents, control dimension, rows per agent (unused rows are padding).
    intervened, infeasible : float
        Fractions of agents given violated close-neighbour rows / a coincident neighbour.

    Returns
    -------
    QPProblem
    """
    u_nom = rng.uniform(-0.8, 0.8, size=(B, n))
    e = rng.normal(size=(B, m, n))
    e /= np.linalg.norm(e, axis=2, keepdims=True)
    d = rng.uniform(2.5, 8.0, size=(B, m))
    close = rng.random(B) < intervened
    n_close = rng.integers(1, 4, size=B)
    for j in range(3):  # close neighbours roughly ahead of the nominal motion
        rows = close & (n_close > j)
        ahead = u_nom[rows] / np.linalg.norm(u_nom[rows], axis=1, keepdims=True)
        e[rows, j] = -ahead + 0.4 * rng.normal(size=ahead.shape)
        e[rows, j] /= np.linalg.norm(e[rows, j], axis=1, keepdims=True)
        d[rows, j] = rng.uniform(0.55, 0.8, size=rows.sum())
    A = 2.0 * d[..., None] * e
    b = GAMMA * (d**2 - SAFE_RADIUS**2)
    coincident = rng.random(B) < infeasible
    A[coincident, -1] = 0.0
    b[coincident, -1] = -GAMMA * SAFE_RADIUS**2
    padding = np.arange(m)[None, :] >= rng.integers(m // 4, m + 1, size=B)[:, None]
    padding[coincident, -1] = False
    A[padding] = 0.0
    b[padding] = 0.0
    return QPProblem(u_nom, A, b, -np.ones(n), np.ones(n))


def best_time(fn: Callable[[], QPSolution], repeat: int) -> tuple[float, QPSolution]:
    """Smallest wall time of ``repeat`` calls, and the last result."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t0)
    return min(times), result


def recorded_problems(n_pairs: int, model: str, steps: int = 40,
                      every: int = 8) -> list[tuple[QPProblem, np.ndarray]]:
    """The shield's batched QPs (with their fallback controls) every ``every`` steps of a
    shielded run of the nominal policy (seed 0) at ``n_pairs`` pairs."""
    import aeroground_env
    from agents import NominalPolicy
    from shields import CBFShield, ShieldConfig

    env = CBFShield(aeroground_env.parallel_env(n_pairs=n_pairs, uav_model=model),
                    ShieldConfig())
    policy = NominalPolicy(env)
    obs, _ = env.reset(seed=0)
    problems = []
    for step in range(1, steps + 1):
        actions = policy.act(obs)
        if step % every == 0:
            problems.append(env.qp_problem(actions)[1:])
        obs, *_ = env.step(actions)
    return problems


def compare_recorded(pairs: list[int], repeat: int) -> None:
    """Print fast and compiled, microseconds per agent, on recorded problems."""
    try:
        solve(cbf_batch(np.random.default_rng(0), 10, 3, 4), "compiled")  # compile (or load)
        backends = ("fast", "compiled")
    except ImportError:
        print(f"({NEEDS_NUMBA}; fast only)")
        backends = ("fast",)
    print(f"\nrecorded shield problems: best of {repeat} calls, mean over the problems "
          f"(microseconds per agent)")
    print(f"{'N':>5} {'model':>9} {'agents':>6} {'moved':>5} {'fast':>7} {'compiled':>8} "
          f"{'fast/compiled':>13}")
    for n_pairs in pairs:
        for model in ("kinematic", "dynamic"):
            problems = recorded_problems(n_pairs, model)
            us: dict[str, list[float]] = {backend: [] for backend in backends}
            moved = []
            for problem, fallback in problems:
                for backend in backends:
                    t, sol = best_time(lambda p=problem, f=fallback, b=backend:
                                       solve(p, b, fallback=f), repeat)
                    us[backend].append(1e6 * t / problem.batch_size)
                moved.append(np.count_nonzero((sol.u != problem.u_nom).any(axis=1)))
            fast = float(np.mean(us["fast"]))
            compiled = float(np.mean(us["compiled"])) if "compiled" in us else np.nan
            print(f"{n_pairs:>5} {model:>9} {problems[0][0].batch_size:>6} "
                  f"{np.mean(moved):>5.0f} {fast:>7.3f} {compiled:>8.3f} "
                  f"{fast / compiled:>13.1f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=3, help="control dimension")
    parser.add_argument("--m", type=int, default=16, help="rows per agent")
    parser.add_argument("--sample", type=int, default=40, help="agents for the slow backends")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--pairs", type=int, nargs="*", default=[100, 1000],
                        help="N of the recorded shield problems (none: skip them)")
    parser.add_argument("--repeat", type=int, default=20, help="calls per recorded problem")
    parser.add_argument("--recorded-only", action="store_true",
                        help="only fast vs compiled on the recorded problems")
    args = parser.parse_args()
    if not args.recorded_only:
        random_batches(args)
    if args.pairs:
        compare_recorded(args.pairs, args.repeat)


def random_batches(args: argparse.Namespace) -> None:
    """The table of the synthetic CBF batches (all backends but compiled)."""
    rng = np.random.default_rng(args.seed)

    header = f"{'B':>5} {'intervened':>10} {'relaxed':>7} {'fast/agent':>11} {'fast/interv.':>12}"
    header += f" {'fast, none':>10} {'clarabel':>9} {'cvxpy':>9}   (microseconds)"
    print(f"n = {args.n}, m = {args.m}")
    print(header)
    solve(cbf_batch(rng, 50, args.n, args.m), "cvxpy")  # import and compile outside timing
    for B in (20, 200, 2000):
        problem = cbf_batch(rng, B, args.n, args.m)
        t_fast, sol = best_time(lambda p=problem: solve(p, "fast"), repeat=20)
        moved = np.count_nonzero((sol.u != problem.u_nom).any(axis=1))
        passing = cbf_batch(rng, B, args.n, args.m, intervened=0.0, infeasible=0.0)
        t_none, _ = best_time(lambda p=passing: solve(p, "fast"), repeat=20)
        sample = problem.subset(rng.choice(B, size=min(B, args.sample), replace=False))
        t_clarabel, _ = best_time(lambda p=sample: solve(p, "clarabel"), repeat=2)
        t_cvxpy, _ = best_time(lambda p=sample: solve(p, "cvxpy"), repeat=2)
        us = 1e6
        print(
            f"{B:>5} {moved:>10} {int(np.count_nonzero(sol.status == Status.RELAXED)):>7}"
            f" {us * t_fast / B:>11.1f} {us * t_fast / max(moved, 1):>12.1f}"
            f" {us * t_none / B:>10.2f} {us * t_clarabel / sample.batch_size:>9.0f}"
            f" {us * t_cvxpy / sample.batch_size:>9.0f}"
        )


if __name__ == "__main__":
    main()
