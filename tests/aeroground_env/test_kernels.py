"""The env's compiled kernels give NumPy's values bit for bit, and the choice between them
(``aeroground_env.kernels``) never stalls a step or turns a failure into a wrong answer."""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

import aeroground_env
from aeroground_env import dynamics, kernels, observations, pairs, tasks
from aeroground_env.config import EnvConfig, QuadrotorParams
from aeroground_env.observations import ObservationInputs

ROOT = Path(__file__).resolve().parents[2]
HAS_NUMBA = importlib.util.find_spec("numba") is not None
needs_numba = pytest.mark.skipif(not HAS_NUMBA, reason="numba not installed")


@pytest.fixture
def undecided(monkeypatch: pytest.MonkeyPatch) -> None:
    """A process that has not decided yet, with no $AEROGROUND_ENV_KERNELS."""
    monkeypatch.setattr(kernels, "_decided", [])
    monkeypatch.delenv(kernels.KERNELS_ENV, raising=False)


def _use(monkeypatch: pytest.MonkeyPatch, which: str) -> None:
    """Every world, however small, takes ``which`` ("numpy" or "compiled")."""
    monkeypatch.setattr(kernels, "MIN_ROWS", 0)
    if which == "numpy":
        monkeypatch.setattr(kernels, "_decided", [None])
    else:
        from aeroground_env import compiled

        monkeypatch.setattr(kernels, "_decided", [compiled])


def _inputs(rng: np.random.Generator, n: int, scalars: bool) -> ObservationInputs:
    def f(*shape):
        x = rng.normal(size=shape) * rng.choice([1e-9, 1.0, 1e6], size=shape)
        x[rng.random(shape) < 0.05] = -0.0
        return x

    return ObservationInputs(
        is_uav=rng.random(n) < 0.5, control_pos=f(n, 3), control_vel=f(n, 3),
        heading=f(n, 2), body_pos=f(n, 3), body_vel=f(n, 3), setpoint_pos=f(n, 3),
        setpoint_vel=f(n, 3), partner=rng.permutation(n), docked=rng.random(n) < 0.3,
        box_dist=f(n, 5),
        landing_signal=bool(rng.random() < 0.5) if scalars else rng.random(n) < 0.5,
        progress=float(rng.random()) if scalars else rng.random(n),
    )


def _bits(x: np.ndarray) -> np.ndarray:
    return x.view(np.uint32 if x.dtype == np.float32 else np.uint64)


def _same(got: np.ndarray, want: np.ndarray, name: str = "") -> None:
    """Bit for bit, but for a NaN's sign and payload (which IEEE leaves open; a non-finite
    state stops the world anyway): NaN at the same places, every other bit equal."""
    assert got.dtype == want.dtype and got.shape == want.shape, name
    nan = np.isnan(want)
    np.testing.assert_array_equal(np.isnan(got), nan, err_msg=name)
    np.testing.assert_array_equal(_bits(np.where(nan, 0, got)), _bits(np.where(nan, 0, want)),
                                  err_msg=name)


@needs_numba
@pytest.mark.parametrize("empty", ["none", "some", "all"])
@pytest.mark.parametrize(("n", "k", "scalars"), [(1, 0, True), (7, 1, False), (300, 4, True),
                                                  (64, 6, False)])
def test_observations_kernel_is_numpy_bit_for_bit(monkeypatch, n, k, scalars, empty) -> None:
    rng = np.random.default_rng(n * 10 + k)
    inp = _inputs(rng, n, scalars)
    neighbours = rng.integers(0, n, size=(n, k))
    if empty == "some" and k:
        neighbours[rng.random((n, k)) < 0.3] = -1
    elif empty == "all":
        neighbours[:] = -1
    _use(monkeypatch, "numpy")
    want = observations.build_observations(inp, neighbours)
    _use(monkeypatch, "compiled")
    got = observations.build_observations(inp, neighbours)
    assert got.dtype == np.float32 and got.shape == want.shape
    np.testing.assert_array_equal(_bits(got), _bits(want))


@needs_numba
@pytest.mark.parametrize(("p", "c", "d"), [(1, 1, 3), (40, 12, 3), (500, 6, 4), (9, 9, 2)])
def test_sort_kernel_is_numpy_bit_for_bit(monkeypatch, p, c, d) -> None:
    rng = np.random.default_rng(p + c + d)
    points = rng.normal(size=(p, d)) * 10
    points[rng.random((p, d)) < 0.1] = 0.0
    candidates = rng.integers(0, p, size=(p, c))
    if c > 2:
        candidates[:, 2] = candidates[:, 1]  # equal distances keep their order
        points[rng.integers(0, p)] = np.nan  # NaN last, as NumPy sorts it
    _use(monkeypatch, "numpy")
    want = pairs.sort_by_distance(points, candidates)
    _use(monkeypatch, "compiled")
    got = pairs.sort_by_distance(points, candidates)
    for g, w in zip(got, want, strict=True):
        assert g.dtype == w.dtype
        np.testing.assert_array_equal(_bits(g) if g.dtype.kind == "f" else g,
                                      _bits(w) if w.dtype.kind == "f" else w)


@needs_numba
@pytest.mark.parametrize("case", ["random", "limits", "non-finite"])
def test_quadrotor_kernels_are_numpy_bit_for_bit(monkeypatch, case) -> None:
    rng = np.random.default_rng(len(case))
    n = 400
    state = dynamics.QuadState(rng.normal(size=(n, 3)) * 5, rng.normal(size=(n, 3)),
                               rng.normal(size=(n, 3)) * 0.4, rng.normal(size=(n, 3)))
    command = rng.uniform(-3, 3, (n, 3))
    params = QuadrotorParams()
    if case == "limits":  # at rest on the command (no horizontal force), a full-thrust dive
        command[: n // 4] = state.vel[: n // 4]  # and climb, tilts near the limit
        command[n // 4: n // 2] = [[0.0, 0.0, -50.0], [40.0, 40.0, 60.0]] * (n // 8)
        state.att[n // 2:, :2] = rng.choice([-1.4, 1.4], size=(n - n // 2, 2))
        params = QuadrotorParams(max_tilt=1.2, n_substeps=3)
    elif case == "non-finite":
        state.vel[::17, 1] = np.nan
        state.att[::23, 0] = np.inf
    _use(monkeypatch, "numpy")
    with np.errstate(all="ignore"):
        want = dynamics.step_quadrotor(state, command, params, 0.1)
        _use(monkeypatch, "compiled")
        got = dynamics.step_quadrotor(state, command, params, 0.1)
    for name in ("pos", "vel", "att", "att_rate"):
        _same(getattr(got, name), getattr(want, name), name)


_UGV = EnvConfig(n_pairs=1)
_UGV_LIMITS = dict(offset=_UGV.offset, half_track=_UGV.half_track,
                   wheel_speed_max=_UGV.wheel_speed_max, omega_max=_UGV.omega_max, dt=_UGV.dt)


@needs_numba
@pytest.mark.parametrize("case", ["random", "wrap", "given-heading", "fortran", "saturated",
                                  "non-finite"])
def test_unicycle_kernels_are_numpy_bit_for_bit(monkeypatch, case) -> None:
    """The closed form's kernels (every command below the limits) and, where one may
    saturate, NumPy's sub-steps: the same step either way, every output bit."""
    from aeroground_env import compiled

    rng = np.random.default_rng(len(case))
    n = 700
    pose = np.column_stack([rng.uniform(-10, 10, (n, 2)), rng.uniform(-7, 7, n)])
    u = rng.uniform(-1, 1, (n, 2)) * _UGV.v_ugv_max * 0.55  # never saturates (|u| < 0.8)
    u[: n // 5] = 0.0
    u[n // 5: n // 4, 1] = -0.0
    heading = None
    if case == "wrap":  # the turn's and the end heading's wrap at and across +-pi, huge angles
        pose[:, 2] = rng.choice([np.pi, -np.pi, 0.0, -0.0, 2 * np.pi, 3 * np.pi, -3 * np.pi,
                                 np.nextafter(np.pi, 0), 1e6, -1e9], n)
        u[n // 2:] = np.column_stack([np.cos(pose[n // 2:, 2] + np.pi),
                                      np.sin(pose[n // 2:, 2] + np.pi)]) * 0.5
    elif case == "given-heading":
        heading = dynamics.headings(pose[:, 2])
    elif case == "fortran":  # arctan2 on the reference's own views of the commands
        u = np.asfortranarray(u)
    elif case == "saturated":
        u[::9] *= 3.0
    elif case == "non-finite":
        pose[::31, 2] = np.nan
        pose[::37, 0] = np.inf
    step = dict(**_UGV_LIMITS, n_substeps=_UGV.ugv_substeps, heading=heading)
    _use(monkeypatch, "numpy")
    with np.errstate(all="ignore"):
        want = dynamics.step_ugv(pose, u, **step)
        _use(monkeypatch, "compiled")
        got = dynamics.step_ugv(pose, u, **step)
        if case == "saturated":  # declined: the sub-steps are NumPy's
            with pytest.raises(compiled.Decline):
                compiled.unicycle_step(pose, u, **_UGV_LIMITS, heading=heading)
        else:
            direct = compiled.unicycle_step(pose, u, **_UGV_LIMITS, heading=heading)
            _same(direct.pose, want.pose, "direct pose")
    for name in ("pose", "v", "omega", "r1", "r2", "heading"):
        _same(getattr(got, name), getattr(want, name), name)
    np.testing.assert_array_equal(got.saturated, want.saturated)


@needs_numba
def test_uav_loop_kernel_is_numpy_bit_for_bit(monkeypatch) -> None:
    rng = np.random.default_rng(8)
    loops = tasks.make_tasks(EnvConfig(n_pairs=300), rng)
    period = loops.uav_knots[:, -1]
    times = [0.0, 3.7, float(period.max()) * 2.5, rng.uniform(0, 100, 300),
             loops.uav_knots[:, 2].copy(), period.copy()]  # on a knot, at the period
    for t in times:
        _use(monkeypatch, "numpy")
        want = tasks.uav_setpoint(loops, t)
        _use(monkeypatch, "compiled")
        got = tasks.uav_setpoint(loops, t)
        for g, w in zip(got, want, strict=True):
            _same(g, w)


@needs_numba
@pytest.mark.parametrize("copy_pairs", [None, 1, 2])
@pytest.mark.parametrize("k", [0, 1, 4, 7])
def test_neighbour_slots_are_numpy_slots(monkeypatch, k, copy_pairs) -> None:
    rng = np.random.default_rng(k)
    q = 40
    points = rng.normal(size=(2 * q, 3)) * 3
    if copy_pairs is None:  # two copies far apart: no neighbour across (the distance limit)
        copy = np.tile(np.arange(q) // (q // 2), 2)
        points = np.column_stack([points, copy * observations.COPY_SPACING])
    tree = cKDTree(points)
    partner = np.concatenate([np.arange(q) + q, np.arange(q)])
    answers = []
    for which in ("numpy", "compiled"):
        _use(monkeypatch, which)
        kept = pairs.NearestList()
        answers.append([observations.nearest_neighbours(tree, points, partner, k, kept,
                                                        copy_pairs) for _ in range(2)])
    for got, want in zip(*answers[::-1], strict=True):
        assert got.dtype == want.dtype
        np.testing.assert_array_equal(got, want)


@needs_numba
def test_the_kernels_max_and_min_are_numpys_on_ties_and_nan() -> None:
    from aeroground_env import compiled

    values = [-0.0, 0.0, 1.0, -1.0, np.inf, -np.inf, np.nan]
    for a in values:
        for b in values:
            for mine, theirs in ((compiled._maximum, np.maximum), (compiled._minimum, np.minimum)):
                got, want = mine(a, b), float(theirs(np.array([a] * 20), np.array([b] * 20))[0])
                assert _bits(np.array([got if not np.isnan(got) else 0.0]))[0] == _bits(
                    np.array([want if not np.isnan(want) else 0.0]))[0], (mine, a, b)
                assert np.isnan(got) == np.isnan(want)


@needs_numba
@pytest.mark.parametrize(("p", "d"), [(1, 3), (60, 3), (800, 3), (300, 4), (40, 2)])
def test_pair_filter_kernel_is_numpy_bit_for_bit(monkeypatch, p, d) -> None:
    """The kept pairs within the distance asked (``PairList.within``'s filter): the same pairs
    in the same order, on points with signed zeros and every magnitude, pairs exactly at the
    limit, NaN points, coincident points; and the squared distances summed coordinate by
    coordinate, as the kernel sums them."""
    rng = np.random.default_rng(p * d)
    points = rng.normal(size=(p, d)) * rng.choice([1e-6, 1.0, 1e3], size=(p, 1))
    points[rng.random((p, d)) < 0.1] = -0.0
    if p > 3:
        points[1] = points[0]
        points[2, 0] = np.nan
    i, j = np.triu_indices(p, 1)
    chosen = rng.permutation(len(i))[:4000]
    kept = np.column_stack([i[chosen], j[chosen]]).astype(np.intp)
    squared = pairs.squared_distances(points, kept[:, 1], kept[:, 0])
    limits = [0.0, 1.0, float(np.nanmedian(squared)) if len(squared) else 1.0, np.inf]
    limits += [float(x) for x in rng.choice(squared[np.isfinite(squared)], 3)] \
        if np.isfinite(squared).any() else []  # pairs exactly at the limit
    for limit in limits:
        _use(monkeypatch, "numpy")
        want = kept[squared <= limit]
        from aeroground_env import compiled

        got = compiled.pairs_within(points, kept, limit)
        assert got.dtype == want.dtype
        np.testing.assert_array_equal(got, want)
    rel = points[kept[:, 0]] - points[kept[:, 1]]
    by_hand = np.zeros(len(kept))
    for k in range(d):
        by_hand = by_hand + rel[:, k] * rel[:, k]
    _same(squared, by_hand)
    finite, kept_list, answers = np.nan_to_num(points), pairs.PairList(skin=0.5), []
    for which in ("numpy", "compiled"):  # the list's own answer, built once, filtered by each
        _use(monkeypatch, which)
        answers.append(kept_list.within(cKDTree(finite), finite, 1.0))
    np.testing.assert_array_equal(answers[0], answers[1])


@needs_numba
@pytest.mark.parametrize(("p", "d"), [(1, 3), (9, 2), (300, 3), (500, 4)])
def test_brute_force_kernel_is_numpy_but_for_which_tie_at_the_last_place(monkeypatch, p,
                                                                           d) -> None:
    """The c nearest of a few points from their distances to every point
    (``pairs.nearest_by_distance``): NumPy's distances bit for bit and its indices, on every
    magnitude, coincident points, a batched world's 4-D points (other copies a million metres
    off, so many distances tie), every c up to all the points; indices may differ only among
    points exactly at the c-th distance, which NumPy's ``argpartition`` leaves open."""
    from aeroground_env import compiled

    rng = np.random.default_rng(p * d)
    for trial in range(6):
        points = rng.uniform(0.0, 15.0, size=(p, d)) * 10.0 ** rng.integers(-3, 3)
        if d == 4:
            points[:, 3] = rng.integers(0, 3, p) * 1e6
        if p > 3:
            points[1] = points[0]
        rows = rng.choice(p, size=min(p, 1 + 13 * trial), replace=False)
        c = int(rng.integers(1, p + 1)) if trial else p
        _use(monkeypatch, "numpy")
        want_d, want_i = pairs.nearest_by_distance(points, rows, c)
        got_d, got_i = compiled.nearest_by_distance(points, rows, c)
        _same(got_d, want_d)
        assert got_i.dtype == want_i.dtype == np.intp
        differ = got_i != want_i
        np.testing.assert_array_equal(want_d[differ], np.broadcast_to(want_d[:, -1:],
                                                                      want_d.shape)[differ])
        assert all(len(set(row)) == c for row in got_i.tolist())


@needs_numba
@pytest.mark.parametrize(("p", "c", "d"), [(1, 1, 3), (40, 12, 3), (300, 20, 4), (9, 9, 2)])
def test_nearest_step_kernel_is_numpy_bit_for_bit(monkeypatch, p, c, d) -> None:
    """A kept nearest list's step (``pairs.nearest_step``): the odometer's reading, the sorted
    candidates, the distances and the points to query again, NumPy's bit for bit: with and
    without the motion since the last step, reaches near the tolerance, every magnitude, a
    NaN point (the odometer NaN, every point stale, as NumPy's max propagates it)."""
    from aeroground_env import compiled

    rng = np.random.default_rng(p * c + d)
    for trial in range(6):
        points = rng.normal(size=(p, d)) * 10.0 ** rng.integers(-3, 3)
        at = points + rng.normal(size=(p, d)) * 1e-2
        last = None if trial % 3 == 0 else points + rng.normal(size=(p, d)) * 1e-2
        candidates = rng.integers(0, p, size=(p, c)).astype(np.intp)
        squared = pairs.squared_distances(points, candidates)
        bound = np.sqrt(squared.max(axis=1)) + rng.choice([-1e-9, 0.0, 1e-3, 1.0], size=p)
        odometer = rng.uniform(0.0, 1e-2, p)
        if trial == 5 and p > 1:
            points[p // 2, 0] = np.nan
        k = int(rng.integers(1, c + 1))
        _use(monkeypatch, "numpy")
        want = pairs.nearest_step(points, last, at, bound, odometer, 0.01 * trial,
                                  candidates.copy(), k)
        got = compiled.nearest_step(points, last, at, bound, odometer, 0.01 * trial,
                                    candidates.copy(), k)
        _same(np.array([got[0]]), np.array([want[0]]), "travelled")
        np.testing.assert_array_equal(got[1], want[1])
        _same(got[2], want[2], "distances")
        np.testing.assert_array_equal(got[3], want[3])
        assert got[3].dtype == want[3].dtype == np.intp
        if trial == 5 and p > 1 and last is not None:
            assert np.isnan(got[0]) and len(got[3]) == p
    for wrong in (points[:-1], np.concatenate([points, points])):  # not one row per list
        with pytest.raises(compiled.Decline):
            compiled.nearest_step(wrong, None, at, bound, odometer, 0.0, candidates, 1)


@needs_numba
def test_brute_force_kernel_keeps_the_lowest_indices_on_a_lattice() -> None:
    """On a lattice (many exactly equal distances) the kernel's c nearest are the first c of
    every point by (distance, index), the c-th place's tie included; and it declines points
    that are not finite (the lists take the tree then) and a c beyond the points."""
    from aeroground_env import compiled

    grid = np.stack(np.meshgrid(*[np.arange(4.0)] * 3, indexing="ij"), -1).reshape(-1, 3)
    rows = np.array([0, 21, 63, 5, 21])
    for c in (1, 2, 7, 9, 27, 64):
        dist, idx = compiled.nearest_by_distance(grid, rows, c)
        for r, d, i in zip(rows, dist, idx, strict=True):
            squared = pairs.squared_distances(grid, np.arange(64)[None, :], np.array([[r]]))[0]
            first = np.lexsort((np.arange(64), squared))[:c]
            np.testing.assert_array_equal(i, first)
            _same(d, np.sqrt(squared[first]))
    bad = grid.copy()
    bad[3, 1] = np.nan
    for args in ((bad, rows, 4), (grid, rows, 65), (grid, rows, 0), (grid, rows + 64, 4)):
        with pytest.raises(compiled.Decline):
            compiled.nearest_by_distance(*args)


@needs_numba
def test_nearest_list_with_the_kernels_queries_more_points_without_the_tree(
        monkeypatch) -> None:
    """With the compiled kernels a kept nearest list answers up to
    ``COMPILED_BRUTE_FORCE_MAX`` points queried again without building the tree (NumPy's
    answer, BRUTE_FORCE_MAX), and its answers stay the tree's."""
    rng = np.random.default_rng(5)
    points = rng.uniform(0.0, 20.0, size=(600, 3))
    built: list[int] = []

    def source(pts: np.ndarray):
        def tree() -> cKDTree:
            built.append(len(pts))
            return cKDTree(pts)
        return tree

    seen = {"numpy": set(), "compiled": set()}
    for which in ("numpy", "compiled"):
        _use(monkeypatch, which)
        near, walk = pairs.NearestList(), np.random.default_rng(6)
        moved = points
        for step in range(40):
            moved = moved + walk.normal(scale=0.02, size=points.shape)
            before, queried = len(built), near.queried
            got_d, got_i = near.query(source(moved), moved, 6)
            want_d, want_i = cKDTree(moved).query(moved, k=6)
            np.testing.assert_array_equal(got_i, want_i)
            _same(got_d, want_d)
            again = near.queried - queried
            if step:
                seen[which].add((again, len(built) > before))
    assert any(pairs.BRUTE_FORCE_MAX < a <= pairs.COMPILED_BRUTE_FORCE_MAX and not tree
               for a, tree in seen["compiled"])
    assert all(tree == (a > pairs.BRUTE_FORCE_MAX) for a, tree in seen["numpy"] if a)
    assert all(tree == (a > pairs.COMPILED_BRUTE_FORCE_MAX) for a, tree in seen["compiled"]
               if a)


@needs_numba
def test_inputs_the_kernels_do_not_take_are_numpys(monkeypatch) -> None:
    """Shapes NumPy broadcasts, indices it refuses, layouts and dtypes it keeps: NumPy answers
    the call (or raises what it raises) and the kernels stay chosen, with no new signature."""
    from aeroground_env import compiled

    _use(monkeypatch, "compiled")
    for kernel, args in zip(compiled._kernels(), compiled._warm_args(), strict=True):
        kernel(*args)  # each kernel's one signature, loaded or compiled now
    signatures = [len(k.signatures) for k in compiled._kernels()]
    assert signatures == [1] * len(signatures)
    rng = np.random.default_rng(11)
    n = 12
    state = dynamics.QuadState(rng.normal(size=(n, 3)), rng.normal(size=(n, 3)),
                               rng.normal(size=(n, 3)) * 0.3, rng.normal(size=(n, 3)))
    params = QuadrotorParams()
    answers = {}
    for which in ("compiled", "numpy"):
        _use(monkeypatch, which)
        inp = _inputs(np.random.default_rng(3), n, True)
        broadcast = ObservationInputs(**{**vars(inp), "progress": np.array([0.5]),
                                         "landing_signal": np.array([True])})
        points = np.random.default_rng(4).normal(size=(n, 3))
        cand = np.random.default_rng(5).integers(0, n, size=(n, 4))
        answers[which] = [
            dynamics.step_quadrotor(state, np.ones((1, 3)), params, 0.1).pos,
            dynamics.step_ugv(state.pos.astype(np.float32), np.ones((n, 2)), **_UGV_LIMITS,
                              n_substeps=2).pose,
            dynamics.step_ugv(state.pos, np.ones((1, 2)) * 0.1, **_UGV_LIMITS,
                              n_substeps=2).pose,
            observations.build_observations(broadcast, np.zeros((n, 2), dtype=np.intp)),
            pairs.sort_by_distance(points.astype(np.float32), cand)[0],
            pairs.sort_by_distance(points, cand.astype(np.int32))[1],
            pairs.sort_by_distance(points, np.asfortranarray(cand))[1],
            pairs.PairList(skin=0.1).within(cKDTree(points), points.astype(np.float32), 1.0),
        ]
        with pytest.raises(IndexError):  # a neighbour that is not there
            observations.build_observations(inp, np.full((n, 2), n, dtype=np.intp))
    for got, want in zip(answers["compiled"], answers["numpy"], strict=True):
        if got.dtype.kind == "f":
            _same(got, want)
        else:
            assert got.dtype == want.dtype
            np.testing.assert_array_equal(got, want)
    _use(monkeypatch, "compiled")
    assert kernels._decided == [compiled]
    assert [len(k.signatures) for k in compiled._kernels()] == signatures


def _rollout(make, steps: int) -> list[np.ndarray]:
    env = make()
    obs = env.reset() if hasattr(env, "num_envs") else env.reset(seed=3)[0]
    rng = np.random.default_rng(0)
    out = []
    for _ in range(steps):
        if isinstance(obs, dict):
            obs, *_ = env.step({a: rng.uniform(-1, 1, env.action_space(a).shape)
                                for a in env.agents})
            out.append(np.stack(list(obs.values())))
        else:
            obs, *_ = env.step(rng.uniform(-1, 1, (env.num_envs, 3)).astype(np.float32))
            out.append(np.array(obs))
    return out


@needs_numba
@pytest.mark.parametrize("make", [
    lambda: aeroground_env.parallel_env(n_pairs=12, landing_time=1.0),  # the k-nearest list
    lambda: aeroground_env.parallel_env(n_pairs=6, uav_model="dynamic", landing_time=1.0),
    lambda: aeroground_env.vector_env(16, seed=1, n_pairs=3, infos="none"),  # copy-mates
    lambda: aeroground_env.vector_env(8, seed=1, n_pairs=5, infos="none"),
], ids=["env", "env-dynamic", "batched-small-copies", "batched"])
def test_episodes_are_the_same_with_either(monkeypatch, make) -> None:
    _use(monkeypatch, "numpy")
    want = _rollout(make, 25)
    _use(monkeypatch, "compiled")
    got = _rollout(make, 25)
    for g, w in zip(got, want, strict=True):
        np.testing.assert_array_equal(_bits(g), _bits(w))
    from aeroground_env import compiled

    # one signature each, the one load_cached loads: another would be compiled in a step
    assert all(len(k.signatures) <= 1 for k in compiled._kernels())


def test_small_worlds_take_numpy_without_deciding(undecided) -> None:
    assert kernels.compiled_for(kernels.MIN_ROWS - 1) is None
    assert kernels._decided == [] and kernels.KERNELS_ENV not in os.environ


def test_the_environment_variable_fixes_the_choice(undecided, monkeypatch) -> None:
    monkeypatch.setenv(kernels.KERNELS_ENV, "numpy")
    assert kernels.compiled_for(10**6) is None
    monkeypatch.setattr(kernels, "_decided", [])
    monkeypatch.setenv(kernels.KERNELS_ENV, "")  # set but empty: as if unset
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None)
    assert kernels.compiled_for(10**6) is None
    monkeypatch.setattr(kernels, "_decided", [])
    monkeypatch.setenv(kernels.KERNELS_ENV, "numba")
    with pytest.raises(ValueError, match="AEROGROUND_ENV_KERNELS must be 'numpy' or 'compiled'"):
        kernels.compiled_for(10**6)


def test_without_numba_it_is_numpy(undecided, monkeypatch) -> None:
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "numba" else real(name, *a))
    assert kernels.compiled_for(10**6) is None
    assert os.environ[kernels.KERNELS_ENV] == "numpy"  # what worker processes inherit
    monkeypatch.setattr(kernels, "_decided", [])
    monkeypatch.setenv(kernels.KERNELS_ENV, "compiled")
    with pytest.raises(ValueError, match="needs numba"):
        kernels.compiled_for(10**6)


@needs_numba
@pytest.mark.parametrize("cached", [True, False])
def test_with_numba_it_takes_the_cached_kernels_or_compiles_them_aside(
        undecided, monkeypatch, cached: bool) -> None:
    from aeroground_env import compiled

    started = []
    monkeypatch.setattr(compiled, "load_cached", lambda: cached)
    monkeypatch.setattr(compiled, "compile_in_background", lambda: started.append(1))
    assert kernels.compiled_for(10**6) is (compiled if cached else None)
    assert started == ([] if cached else [1])
    assert os.environ[kernels.KERNELS_ENV] == ("compiled" if cached else "numpy")


@needs_numba
def test_a_kernel_that_raises_is_answered_by_numpy(monkeypatch) -> None:
    from aeroground_env import compiled

    rng = np.random.default_rng(5)
    inp, neighbours = _inputs(rng, 20, True), rng.integers(0, 20, size=(20, 3))
    _use(monkeypatch, "numpy")
    want = observations.build_observations(inp, neighbours)
    _use(monkeypatch, "compiled")

    def broken(*args):
        raise RuntimeError("boom")

    monkeypatch.setattr(compiled, "observations", broken)
    with pytest.warns(RuntimeWarning, match="compiled kernels raised RuntimeError"):
        got = observations.build_observations(inp, neighbours)
    np.testing.assert_array_equal(_bits(got), _bits(want))
    assert kernels._decided == [None]  # NumPy from then on, in the workers started too
    assert os.environ[kernels.KERNELS_ENV] == "numpy"


@needs_numba
def test_the_cache_is_filled_in_the_background_and_loaded_without_compiling(
        background_cache) -> None:
    """A fresh numba cache: the first process takes NumPy and starts the compilation; once it
    is done, the next process loads the kernels (no compilation) and takes them."""
    first, second = background_cache(
        kernels.KERNELS_ENV,
        "import aeroground_env.kernels as k, aeroground_env.compiled as c; "
        "print(k.compiled_for(10**6) is None); c._started and c._started[0].wait(timeout=300)",
        "import aeroground_env as e, aeroground_env.kernels as k, aeroground_env.compiled as c; "
        "print(k.compiled_for(10**6) is c); "
        # the steps of a large env and of a batched world of small copies, both models: every
        # kernel with the signature the cache holds, none compiled again
        "[(x.reset(seed=0), x.step({a: x.action_space(a).sample() for a in x.agents})) for x in "
        "(e.parallel_env(n_pairs=150, uav_model=m) for m in ('kinematic', 'dynamic'))]; "
        "v = e.vector_env(64, seed=0, n_pairs=3, uav_model='dynamic', infos='none'); "
        "v.reset(); v.step(v.action_space.sample()[None].repeat(v.num_envs, 0)); "
        "print(sum(sum(f._cache_misses.values()) for f in c._kernels()), len(c._started), "
        "[len(f.signatures) for f in c._kernels()])")
    assert first == ["True"]
    assert second[:3] == ["True", "0", "0"], second
    from aeroground_env import compiled

    assert "".join(second[3:]) == str([1] * len(compiled._kernels())).replace(" ", "")
