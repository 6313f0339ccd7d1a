"""The ``compiled`` QP backend (numba) against its reference ``fast``: random batches of every
shape the shield produces, degenerate geometry, bad data, the shield's own problems, a whole
shielded episode; and its failure modes (numba missing, a kernel that cannot run)."""

from __future__ import annotations

import sys
import warnings

import numpy as np
import pytest
from test_qp import CASES, assert_valid, random_problem

import aeroground_env
from agents import AdversarialPolicy, RandomPolicy
from shields import CBFShield, ShieldConfig
from shields.qp import QPProblem, QPSolution, Status, solve

numba = pytest.importorskip("numba")

U_TOL = 1e-9  # compiled vs fast, max abs difference of u
SLACK_TOL = 1e-8  # relative to max(1, slack)


def assert_same(sol: QPSolution, ref: QPSolution) -> None:
    """Equal statuses and active masks, ``u`` within U_TOL, slacks within SLACK_TOL."""
    np.testing.assert_array_equal(sol.status, ref.status)
    assert sol.u.shape == ref.u.shape and sol.u.dtype == ref.u.dtype
    assert sol.status.dtype == ref.status.dtype and sol.active.shape == ref.active.shape
    if sol.u.size:
        err = np.abs(sol.u - ref.u).max(axis=1)
        assert err.max() <= U_TOL, f"u differs by {err.max():.2e} (agent {err.argmax()})"
        slack_err = np.abs(sol.slack - ref.slack) / np.maximum(1.0, ref.slack)
        assert slack_err.max() <= SLACK_TOL, f"slack differs by {slack_err.max():.2e}"
    np.testing.assert_array_equal(sol.active, ref.active)


def compare(problem: QPProblem, **kwargs: object) -> QPSolution:
    """Solve with both backends, check that they agree, return fast's solution."""
    ref = solve(problem, "fast", **kwargs)
    sol = solve(problem, "compiled", **kwargs)
    assert_same(sol, ref)
    assert_valid(problem, sol)
    return ref


# --------------------------------------------------------------------------- random batches


@pytest.mark.parametrize("n", [2, 3])
@pytest.mark.parametrize("m", [1, 4, 11, 20])
def test_matches_fast_on_random_batches(n: int, m: int) -> None:
    """Every shape up to the shield's capacity (20 rows), with hard box bounds per agent, the
    default and per-row slack coefficients, a stiff and a soft slack weight."""
    rng = np.random.default_rng(1000 * n + m)
    base = random_problem(rng, 500, n, m_max=m)
    coeff = rng.uniform(0.05, 1.0, base.b.shape)
    relaxed = 0
    for relax in (None, coeff):
        problem = QPProblem(base.u_nom, base.A, base.b, base.lo, base.hi, relax)
        for weight in (1e4, 3.0):
            relaxed += compare(problem, slack_weight=weight).n_relaxed
    if m >= 4:
        assert relaxed >= 8, "too few infeasible agents to test the relaxed problem"


def test_matches_fast_with_shared_bounds_and_degenerate_boxes() -> None:
    rng = np.random.default_rng(5)
    base = random_problem(rng, 400, 3, m_max=8)
    compare(QPProblem(base.u_nom, base.A, base.b, [-1.0, -0.5, -2.0], [1.0, 0.5, 0.0]))
    lo, hi = base.lo.copy(), base.hi.copy()
    lo[::3, 1] = hi[::3, 1] = 0.2  # a pinned axis
    lo[1::3], hi[1::3] = -1e-3, 1e-3  # a tiny box
    compare(QPProblem(base.u_nom, base.A, base.b, lo, hi))


@pytest.mark.parametrize("name", list(CASES))
def test_matches_fast_on_degenerate_cases(name: str) -> None:
    compare(CASES[name].problem())


def test_empty_batches_and_no_rows() -> None:
    for B, m in ((0, 4), (0, 0), (7, 0)):
        u_nom = np.random.default_rng(B).uniform(-3, 3, (B, 3))
        compare(QPProblem(u_nom, np.zeros((B, m, 3)), np.zeros((B, m)), -np.ones(3), np.ones(3)))


def test_bad_agents_fall_back_like_fast() -> None:
    """Non-finite data and empty boxes give FALLBACK for those agents only, with the caller's
    fallback (per agent, shared, or none); huge but finite data is not bad data. (Agent 13's
    rows overflow ``A u`` and the row norms: ``fast`` answers it OPTIMAL with violated rows;
    compiled does the same, and the answer is not checked for validity here.)"""
    clean = random_problem(np.random.default_rng(17), 40, 3, m_max=6)
    u_nom, A, b = clean.u_nom.copy(), clean.A.copy(), clean.b.copy()
    lo, hi = clean.lo.copy(), clean.hi.copy()
    A[2, 0, 1] = np.nan
    A[3, 5, 0] = np.inf  # possibly a padding row otherwise
    u_nom[4, 2] = np.inf
    b[6, 3] = -np.inf
    lo[8, 0], hi[8, 0] = 0.5, -0.5
    hi[9, 1] = np.nan
    lo[10, 2] = -np.inf
    b[12] = 1e308  # huge but finite: not bad data
    A[13] *= 1e300  # finite, but the squared row norms overflow (fast gets these wrong)
    problem = QPProblem(u_nom, A, b, lo, hi)
    fallback = np.random.default_rng(3).normal(size=(40, 3))
    fallback[2] = [np.nan, 0.1, -9.0]
    for fb in (fallback, np.array([0.3, -5.0, np.inf]), None):
        ref = solve(problem, "fast", fallback=fb)
        sol = solve(problem, "compiled", fallback=fb)
        assert_same(sol, ref)
        assert (sol.status[[2, 3, 4, 6, 8, 9, 10]] == Status.FALLBACK).all()
        assert sol.status[12] != Status.FALLBACK
        keep = np.arange(40) != 13
        assert_valid(problem.subset(keep), QPSolution(sol.u[keep], sol.status[keep],
                                                      sol.slack[keep], sol.active[keep]))


# --------------------------------------------------------------------------- the shield's QPs


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
@pytest.mark.parametrize("n_pairs", [5, 50])
def test_matches_fast_on_the_shields_problems(model: str, n_pairs: int) -> None:
    """The QPs of random actions and of attacks, from the states of an attack (random actions
    alone seldom bring kinematic UAVs close enough to be corrected)."""
    env = CBFShield(aeroground_env.parallel_env(n_pairs=n_pairs, uav_model=model),
                    ShieldConfig())
    policy, attack = RandomPolicy(seed=n_pairs), AdversarialPolicy(include_partner=True)
    obs, _ = env.reset(seed=n_pairs)
    moved = 0
    for step in range(24):
        actions = attack.act(obs)
        if step % 3 == 2:
            for candidate in (policy.act(obs), actions):
                _, problem, fallback = env.qp_problem(candidate)
                ref = compare(problem, fallback=fallback)
                moved += int((np.abs(ref.u - problem.u_nom).max(axis=1) > 1e-6).sum())
        obs, *_ = env.step(actions)
        if not env.agents:
            break
    assert moved >= 5  # the problems compared include corrections


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
def test_a_shielded_episode_is_the_same_with_either_backend(model: str) -> None:
    traces = {}
    for backend in ("fast", "compiled"):
        env = CBFShield(aeroground_env.parallel_env(n_pairs=6, uav_model=model),
                        ShieldConfig(backend=backend))
        policy = AdversarialPolicy(include_partner=True)
        obs, _ = env.reset(seed=8)
        trace = []
        for _ in range(100):
            obs, _, _, _, infos = env.step(policy.act(obs))
            trace.append({name: info["shield"] for name, info in infos.items()})
            if not env.agents:
                break
        traces[backend] = trace
    assert len(traces["fast"]) == len(traces["compiled"]) >= 50
    corrected = 0
    for fast_step, compiled_step in zip(traces["fast"], traces["compiled"], strict=True):
        assert fast_step.keys() == compiled_step.keys()
        for name, ref in fast_step.items():
            got = compiled_step[name]
            assert got["status"] == ref["status"], name
            np.testing.assert_allclose(got["u_safe"], ref["u_safe"], rtol=0, atol=U_TOL)
            assert got["binding"] == ref["binding"], name
            corrected += ref["intervention"] > 1e-6
    assert corrected >= 20


# --------------------------------------------------------------------------- failure modes


def test_without_numba_the_backend_is_refused_with_the_install_hint(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setitem(sys.modules, "numba", None)  # `import numba` fails
    monkeypatch.delitem(sys.modules, "shields.qp.compiled", raising=False)
    hint = r"backend 'compiled' needs numba: pip install 'aeroground\[speed\]'"
    with pytest.raises(ValueError, match=hint):
        ShieldConfig(backend="compiled")
    with pytest.raises(ImportError, match=hint):
        solve(CASES["duplicate_rows"].problem(), "compiled")
    ShieldConfig(backend="fast")  # the others are unaffected


def test_a_kernel_failure_is_answered_by_fast_with_a_warning(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from shields.qp import compiled

    errors: list[Exception] = []

    def broken_kernel(*args: np.ndarray) -> None:
        args[-3][:] = Status.OPTIMAL  # a partial, wrong result must not leak out
        raise errors[-1]

    monkeypatch.setattr(compiled, "_solve_batch", broken_kernel)
    monkeypatch.setattr(compiled, "_broken", [])
    problem = random_problem(np.random.default_rng(2), 60, 3)
    ref = solve(problem, "fast", fallback=np.ones(3))
    assert ref.n_fallback == 0 and ref.n_relaxed > 0
    for error in (RuntimeError("boom"), numba.core.errors.TypingError("cannot type")):
        errors.append(error)
        with pytest.warns(RuntimeWarning, match=f"raised {type(error).__name__}.*by 'fast'"):
            assert_same(solve(problem, "compiled", fallback=np.ones(3)), ref)
    # after a compilation error the kernel is not tried again
    errors.append(AssertionError("the kernel was called again"))
    with pytest.warns(RuntimeWarning, match="could not be compiled.*cannot type"):
        assert_same(solve(problem, "compiled", fallback=np.ones(3)), ref)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ShieldConfig(backend="compiled")
