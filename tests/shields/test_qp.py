"""Tests of the batched shield QP ``shields.qp``: the fast solver against the cvxpy reference,
degenerate geometry, pass-through, fallback handling and input validation."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
from scipy.optimize import nnls

from shields.qp import BACKENDS, QPProblem, QPSolution, Status, solve

U_TOL = 1e-6  # fast vs reference, max abs difference of u
SLACK_TOL = 1e-5  # relative to max(1, slack)
ROW_TOL = 1e-7  # feasibility of returned solutions


def random_problem(rng: np.random.Generator, B: int, n: int, m_max: int = 12) -> QPProblem:
    """CBF-like random batch: unit-ish gradients, offsets around the origin, padded rows.

    Each agent gets a random number ``0..m_max`` of real rows (the rest padding), a random
    asymmetric box and a nominal control that may leave the box.  The offsets are tuned so
    that pass-through, intervened-feasible and infeasible agents are all common.
    """
    vmax = rng.uniform(0.5, 2.0, size=(B, 1))
    lo = -vmax * rng.uniform(0.5, 1.5, size=(B, n))
    hi = vmax * rng.uniform(0.5, 1.5, size=(B, n))
    u_nom = rng.uniform(-1.6, 1.6, size=(B, n)) * vmax
    A = rng.normal(size=(B, m_max, n))
    A *= rng.uniform(0.3, 2.0, size=(B, m_max, 1)) / np.linalg.norm(A, axis=2, keepdims=True)
    b = rng.normal(0.6, 0.7, size=(B, m_max)) * vmax * np.linalg.norm(A, axis=2)
    padding = np.arange(m_max)[None, :] >= rng.integers(0, m_max + 1, size=B)[:, None]
    A[padding] = 0.0
    b[padding] = 0.0
    return QPProblem(u_nom, A, b, lo, hi)


def assert_matches(sol: QPSolution, ref: QPSolution) -> None:
    """Same statuses, ``u`` within U_TOL, slacks of relaxed agents within SLACK_TOL."""
    mismatched = np.flatnonzero(sol.status != ref.status)
    assert mismatched.size == 0, f"status differs for agents {mismatched[:10]}"
    if sol.u.size:
        err = np.abs(sol.u - ref.u).max(axis=1)
        assert err.max() <= U_TOL, f"u differs by {err.max():.2e} (agent {err.argmax()})"
        slack_err = np.abs(sol.slack - ref.slack) / np.maximum(1.0, ref.slack)
        assert slack_err.max() <= SLACK_TOL, f"slack differs by {slack_err.max():.2e}"


def assert_valid(problem: QPProblem, sol: QPSolution) -> None:
    """Finite, in the box, rows satisfied (with the slack when relaxed), consistent output."""
    B, n = problem.u_nom.shape
    assert sol.u.shape == (B, n) and sol.u.dtype == np.float64
    assert sol.status.shape == (B,) and sol.status.dtype == np.int8
    assert sol.slack.shape == (B,) and sol.active.shape == (B, problem.n_rows)
    assert np.isfinite(sol.u).all() and np.isfinite(sol.slack).all()
    ok = sol.status != Status.FALLBACK
    assert (sol.u[ok] >= problem.lo[ok]).all() and (sol.u[ok] <= problem.hi[ok]).all()
    assert (sol.slack >= 0).all() and (sol.slack[sol.status != Status.RELAXED] == 0).all()
    values = np.einsum("bmn,bn->bm", problem.A, sol.u) + problem.b
    optimal = sol.status == Status.OPTIMAL
    relaxed = sol.status == Status.RELAXED
    assert (values[optimal] >= -ROW_TOL).all()
    assert (values[relaxed] + sol.slack[relaxed, None] >= -ROW_TOL).all()


@pytest.fixture(scope="module")
def random_batches() -> list[tuple[QPProblem, QPSolution]]:
    """Two random batches (n = 2 and n = 3, 600 agents each) with their cvxpy reference."""
    rng = np.random.default_rng(20240611)
    batches = []
    for n in (2, 3):
        problem = random_problem(rng, 600, n)
        batches.append((problem, solve(problem, "cvxpy")))
    return batches


def test_fast_matches_cvxpy_on_random_instances(
    random_batches: list[tuple[QPProblem, QPSolution]],
) -> None:
    total = intervened = infeasible = 0
    for problem, ref in random_batches:
        sol = solve(problem, "fast")
        assert_matches(sol, ref)
        assert_valid(problem, sol)
        moved = np.abs(ref.u - problem.u_nom).max(axis=1) > 1e-6
        total += problem.batch_size
        intervened += int(np.count_nonzero(moved & (ref.status == Status.OPTIMAL)))
        infeasible += ref.n_relaxed
    assert total >= 1000
    assert intervened >= 0.2 * total, f"only {intervened}/{total} feasible interventions"
    assert infeasible >= 0.1 * total, f"only {infeasible}/{total} infeasible instances"


def test_clarabel_matches_cvxpy_on_a_sample(
    random_batches: list[tuple[QPProblem, QPSolution]],
) -> None:
    for problem, ref in random_batches:
        sample = slice(0, 100)
        sub = problem.subset(sample)
        sol = solve(sub, "clarabel")
        ref_sample = QPSolution(
            ref.u[sample], ref.status[sample], ref.slack[sample], ref.active[sample]
        )
        assert_matches(sol, ref_sample)
        assert_valid(sub, sol)


def test_fast_matches_cvxpy_with_a_soft_slack() -> None:
    """A small slack weight makes the u/t trade-off of the relaxed problem matter."""
    problem = random_problem(np.random.default_rng(7), 150, 3)
    ref = solve(problem, "cvxpy", slack_weight=3.0)
    assert ref.n_relaxed >= 10
    assert_matches(solve(problem, "fast", slack_weight=3.0), ref)


def test_per_row_slack_coefficients_match_and_protect_a_row() -> None:
    """QPProblem.relax: every backend relaxes ``A u + b + c t >= 0``; a row with a small
    coefficient gives way last."""
    base = random_problem(np.random.default_rng(11), 120, 3)
    coeff = np.random.default_rng(12).uniform(0.05, 1.0, base.b.shape)
    problem = QPProblem(base.u_nom, base.A, base.b, base.lo, base.hi, coeff)
    ref = solve(problem, "cvxpy", slack_weight=30.0)
    assert ref.n_relaxed >= 10
    assert_matches(solve(problem, "fast", slack_weight=30.0), ref)
    # two contradicting rows in 1-D: the protected one keeps (almost) its bound
    A = np.array([[[1.0], [-1.0]]])
    b = np.array([[-0.5, -0.5]])  # u >= 0.5 and u <= -0.5
    for backend in ("fast", "cvxpy", "clarabel"):
        sol = solve(QPProblem(np.zeros((1, 1)), A, b, [-1.0], [1.0], [[1.0, 0.05]]), backend)
        assert sol.status[0] == Status.RELAXED and sol.u[0, 0] < -0.45, backend
    with pytest.raises(ValueError, match="relax"):
        QPProblem(np.zeros((1, 1)), A, b, [-1.0], [1.0], [[1.0, 0.0]])


def test_fast_solutions_are_kkt_points(
    random_batches: list[tuple[QPProblem, QPSolution]],
) -> None:
    """Independent of any reference: ``u - u_nom`` is a non-negative combination of the
    normals of the rows (CBF and box) binding at ``u`` (optimal agents, hard problem)."""
    checked = 0
    for problem, _ in random_batches:
        sol = solve(problem, "fast")
        n = problem.n_vars
        for k in np.flatnonzero(sol.status == Status.OPTIMAL):
            u, step = sol.u[k], sol.u[k] - problem.u_nom[k]
            at_lo, at_hi = u <= problem.lo[k] + 1e-9, u >= problem.hi[k] - 1e-9
            M = np.concatenate([problem.A[k][sol.active[k]], np.eye(n)[at_lo], -np.eye(n)[at_hi]])
            if M.shape[0] == 0:
                assert np.abs(step).max() == 0.0
                continue
            _, residual = nnls(M.T, step)
            assert residual <= 1e-7 * max(1.0, np.abs(step).max()), f"agent {k}: not a KKT point"
            checked += 1
    assert checked >= 300


def test_active_rows_are_the_binding_ones(
    random_batches: list[tuple[QPProblem, QPSolution]],
) -> None:
    problem, _ = random_batches[0]
    sol = solve(problem, "fast")
    values = np.einsum("bmn,bn->bm", problem.A, sol.u) + problem.b
    padding = (problem.A == 0).all(axis=2) & (problem.b == 0)
    np.testing.assert_array_equal(sol.active, (values <= 1e-7) & ~padding)
    assert sol.active.any() and not sol.active[padding].any()


# --------------------------------------------------------------------------- degenerate cases


@dataclass(frozen=True)
class Case:
    """One agent (or an empty batch) with known degenerate geometry."""

    u_nom: list[float]
    A: list[list[float]]
    b: list[float]
    lo: list[float]
    hi: list[float]
    status: Status
    u: list[float] | None = None  # expected solution where known in closed form
    slack: float = 0.0

    def problem(self) -> QPProblem:
        n = len(self.u_nom)
        A = np.asarray(self.A, dtype=float).reshape(1, -1, n)
        b = np.asarray(self.b, dtype=float).reshape(1, -1)
        return QPProblem(np.asarray([self.u_nom], dtype=float), A, b, self.lo, self.hi)


BOX2 = dict(lo=[-2.0, -2.0], hi=[2.0, 2.0])
BOX3 = dict(lo=[-2.0, -2.0, -2.0], hi=[2.0, 2.0, 2.0])
CASES = {
    # x >= 0.5 twice
    "duplicate_rows": Case([0.0, 1.0], [[1, 0], [1, 0]], [-0.5, -0.5], **BOX2,
                           status=Status.OPTIMAL, u=[0.5, 1.0]),
    # x >= 0.5 and 2x >= 1.4 (the second binds)
    "parallel_same_direction": Case([0.0, 1.0], [[1, 0], [2, 0]], [-0.5, -1.4], **BOX2,
                                    status=Status.OPTIMAL, u=[0.7, 1.0]),
    # 0.2 <= x + y <= 0.6
    "opposite_rows_slab": Case([1.0, 1.0], [[1, 1], [-1, -1]], [-0.2, 0.6], **BOX2,
                               status=Status.OPTIMAL, u=[0.3, 0.3]),
    # x >= 0.6 and x <= 0.2: empty slab; the shared slack closes the gap, t = 0.2
    "opposite_rows_empty_slab": Case([0.0, 0.0], [[1, 0], [-1, 0]], [-0.6, 0.2], **BOX2,
                                     status=Status.RELAXED, u=[0.4, 0.0], slack=0.2),
    "zero_row_positive_b": Case([0.0, 0.0], [[0, 0], [0, 1]], [1.0, -0.5], **BOX2,
                                status=Status.OPTIMAL, u=[0.0, 0.5]),
    # coincident agents: zero gradient, h < 0
    "zero_row_negative_b": Case([0.3, -0.2, 0.1], [[0, 0, 0]], [-0.7], **BOX3,
                                status=Status.RELAXED, u=[0.3, -0.2, 0.1], slack=0.7),
    "zero_row_negative_b_with_other_rows": Case(
        [1.0, 0.0, 0.0], [[0, 0, 0], [-1, 0, 0], [0, 0, 0]], [-0.7, 0.5, 0.0], **BOX3,
        status=Status.RELAXED, u=[1.0, 0.0, 0.0], slack=0.7,
    ),
    "u_nom_on_row_boundary": Case([0.5, 0.25], [[1, 0], [0, -2]], [-0.5, 0.5], **BOX2,
                                  status=Status.OPTIMAL, u=[0.5, 0.25]),
    "box_corner": Case([9.0, -7.0, 5.0], [[1, 0, 0]], [1.0], **BOX3,
                       status=Status.OPTIMAL, u=[2.0, -2.0, 2.0]),
    "box_corner_with_binding_row": Case([9.0, 9.0], [[-1, -1]], [3.0], **BOX2,
                                        status=Status.OPTIMAL, u=[1.5, 1.5]),
    "lo_equals_hi_on_one_axis": Case([0.0, 0.0, 1.0], [[1, 1, 0]], [-1.0], lo=[-2, 0.25, -2],
                                     hi=[2, 0.25, 2], status=Status.OPTIMAL, u=[0.75, 0.25, 1.0]),
    "lo_equals_hi_infeasible": Case([0.0, 0.0], [[0, 1]], [-1.0], lo=[-1, 0.5], hi=[1, 0.5],
                                    status=Status.RELAXED, u=[0.0, 0.5], slack=0.5),
    "no_rows": Case([3.0, -0.5], [], [], **BOX2, status=Status.OPTIMAL, u=[2.0, -0.5]),
    # x >= 0, y >= 0, x + y >= 0 all through the origin
    "three_rows_through_one_point_2d": Case([-1.0, -1.0], [[1, 0], [0, 1], [1, 1]],
                                            [0.0, 0.0, 0.0], **BOX2, status=Status.OPTIMAL,
                                            u=[0.0, 0.0]),
    "four_planes_through_one_point_3d": Case(
        [-1.0, -1.0, -1.0], [[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1]], [0.0, 0.0, 0.0, 0.0],
        **BOX3, status=Status.OPTIMAL, u=[0.0, 0.0, 0.0],
    ),
    "row_redundant_over_box": Case([0.0, 0.0], [[1, 0]], [5.0], **BOX2,
                                   status=Status.OPTIMAL, u=[0.0, 0.0]),
    "row_touching_box_corner": Case([1.5, 1.5], [[1, 1]], [-4.0], **BOX2,
                                    status=Status.OPTIMAL, u=[2.0, 2.0]),
    "infeasible_beyond_box": Case([0.0, 0.0], [[1, 0]], [-3.0], **BOX2,
                                  status=Status.RELAXED, u=[2.0, 0.0], slack=1.0),
    "padding_rows_only": Case([0.5, 0.5], [[0, 0], [0, 0]], [0.0, 0.0], **BOX2,
                              status=Status.OPTIMAL, u=[0.5, 0.5]),
}  # fmt: skip


@pytest.mark.parametrize("name", list(CASES))
def test_degenerate_case_matches_cvxpy(name: str) -> None:
    case = CASES[name]
    problem = case.problem()
    ref = solve(problem, "cvxpy")
    sol = solve(problem, "fast")
    assert_matches(sol, ref)
    assert_valid(problem, sol)
    assert sol.status[0] == case.status
    if case.u is not None:
        np.testing.assert_allclose(sol.u[0], case.u, atol=1e-9)
        np.testing.assert_allclose(ref.u[0], case.u, atol=U_TOL)
    np.testing.assert_allclose(sol.slack[0], case.slack, atol=1e-6)


@pytest.mark.parametrize("backend", BACKENDS)
def test_empty_batch(backend: str) -> None:
    problem = QPProblem(
        np.zeros((0, 3)), np.zeros((0, 4, 3)), np.zeros((0, 4)), -np.ones(3), np.ones(3)
    )
    sol = solve(problem, backend)
    assert sol.u.shape == (0, 3) and sol.status.shape == (0,) and sol.active.shape == (0, 4)


@pytest.mark.parametrize("backend", BACKENDS)
def test_zero_rows_batch_is_the_box_projection(backend: str) -> None:
    """No CBF rows: every backend answers the exact clip (solve's shortcut), and bad data
    still gets the fallback control."""
    rng = np.random.default_rng(3)
    u_nom = rng.uniform(-3, 3, size=(50, 3))
    lo, hi = -np.ones((50, 3)), np.ones((50, 3))
    u_nom[4, 1], lo[7, 0] = np.nan, 2.0  # bad data: NaN, lo > hi
    problem = QPProblem(u_nom, np.zeros((50, 0, 3)), np.zeros((50, 0)), lo, hi)
    sol = solve(problem, backend, fallback=np.full(3, 0.5))
    bad = np.isin(np.arange(50), [4, 7])
    np.testing.assert_array_equal(sol.u[~bad], np.clip(u_nom, -1, 1)[~bad])
    assert (sol.status[~bad] == Status.OPTIMAL).all() and sol.active.shape == (50, 0)
    assert (sol.status[bad] == Status.FALLBACK).all() and np.isfinite(sol.u).all()
    np.testing.assert_array_equal(sol.u[4], [0.5, 0.5, 0.5])


# --------------------------------------------------------------------------- pass-through


def test_feasible_u_nom_passes_through_unchanged() -> None:
    rng = np.random.default_rng(11)
    B, m, n = 400, 8, 3
    u_nom = rng.uniform(-1, 1, size=(B, n))
    A = rng.normal(size=(B, m, n))
    b = -np.einsum("bmn,bn->bm", A, u_nom) + rng.uniform(0.0, 1.0, size=(B, m))
    b[:, 0] = -np.einsum("bn,bn->b", A[:, 0], u_nom)  # row 0 binding at u_nom (up to rounding)
    problem = QPProblem(u_nom, A, b, -np.ones(n), np.ones(n))
    sol = solve(problem)
    np.testing.assert_array_equal(sol.u, u_nom)
    assert (sol.status == Status.OPTIMAL).all()
    assert (sol.slack == 0.0).all()


def test_violating_u_nom_is_never_returned() -> None:
    problem = random_problem(np.random.default_rng(5), 500, 2)
    sol = solve(problem)
    violated = (np.einsum("bmn,bn->bm", problem.A, problem.u_nom) + problem.b < -1e-6).any(axis=1)
    assert violated.sum() > 100
    assert (np.abs(sol.u - problem.u_nom).max(axis=1)[violated] > 1e-9).all()


# --------------------------------------------------------------------------- fallback


@pytest.mark.parametrize("backend", BACKENDS)
def test_non_finite_agents_fall_back(backend: str) -> None:
    clean = random_problem(np.random.default_rng(17), 12, 3, m_max=5)
    u_nom, A, b = clean.u_nom.copy(), clean.A.copy(), clean.b.copy()
    lo, hi = clean.lo.copy(), clean.hi.copy()
    A[2, 0, 1] = np.nan
    u_nom[4, 2] = np.inf
    b[6, 3] = -np.inf
    lo[8, 0], hi[8, 0] = 0.5, -0.5  # empty box
    hi[9, 1] = np.nan
    broken = [2, 4, 6, 8, 9]
    fallback = np.full((12, 3), 5.0)
    fallback[2] = [np.nan, 0.1, -9.0]
    problem = QPProblem(u_nom, A, b, lo, hi)
    sol = solve(problem, backend, fallback=fallback)
    ref = solve(clean, backend)

    assert (sol.status[broken] == Status.FALLBACK).all()
    np.testing.assert_array_equal(sol.u[2], np.clip([0.0, 0.1, -9.0], lo[2], hi[2]))
    for k in (4, 6):
        np.testing.assert_array_equal(sol.u[k], np.clip(fallback[k], lo[k], hi[k]))
    assert np.isfinite(sol.u).all() and np.isfinite(sol.slack).all()
    assert (sol.slack[broken] == 0.0).all()
    others = np.setdiff1d(np.arange(12), broken)
    np.testing.assert_array_equal(sol.status[others], ref.status[others])
    np.testing.assert_allclose(sol.u[others], ref.u[others], atol=1e-12)


def test_default_fallback_is_zero_clipped_into_the_box() -> None:
    problem = QPProblem([[np.nan, 0.0]], np.zeros((1, 1, 2)), [[1.0]], [0.5, -1.0], [1.0, 1.0])
    sol = solve(problem)
    assert sol.status[0] == Status.FALLBACK
    np.testing.assert_array_equal(sol.u[0], [0.5, 0.0])


# --------------------------------------------------------------------------- validation


GOOD = dict(
    u_nom=np.zeros((4, 2)), A=np.zeros((4, 3, 2)), b=np.zeros((4, 3)), lo=-np.ones(2), hi=np.ones(2)
)
BAD_SHAPES = {
    "u_nom": np.zeros(4),
    "A": np.zeros((4, 3, 3)),
    "b": np.zeros((4, 2)),
    "lo": np.zeros((3, 2)),
    "hi": np.zeros(3),
}


@pytest.mark.parametrize("field", list(BAD_SHAPES))
def test_bad_shape_raises_naming_the_field(field: str) -> None:
    with pytest.raises(ValueError, match=rf"QPProblem\.{field}\b"):
        QPProblem(**{**GOOD, field: BAD_SHAPES[field]})


def test_bounds_broadcast_to_the_batch() -> None:
    problem = QPProblem(**GOOD)
    assert problem.lo.shape == (4, 2) and problem.hi.shape == (4, 2)
    assert (problem.batch_size, problem.n_vars, problem.n_rows) == (4, 2, 3)


def test_unknown_backend_raises() -> None:
    with pytest.raises(ValueError, match="fast, clarabel, cvxpy"):
        solve(QPProblem(**GOOD), "osqp")


@pytest.mark.parametrize("weight", [0.0, -1.0, np.inf, np.nan])
def test_bad_slack_weight_raises(weight: float) -> None:
    with pytest.raises(ValueError, match="slack_weight"):
        solve(QPProblem(**GOOD), slack_weight=weight)


def test_bad_fallback_shape_raises() -> None:
    with pytest.raises(ValueError, match="fallback"):
        solve(QPProblem(**GOOD), fallback=np.zeros((3, 2)))
