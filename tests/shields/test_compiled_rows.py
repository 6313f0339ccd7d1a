"""The shield's compiled pair rows (``shields.compiled``) give NumPy's bits, decline what they do
not take, and are chosen as a companion of the env's kernels (never compiled in a step)."""

from __future__ import annotations

import dataclasses
import importlib.util
import sys
import warnings
import zlib

import numpy as np
import pytest

import aeroground_env
from aeroground_env import EnvConfig, kernels
from shields import CBFShield, ShieldConfig
from shields.constraints import AA, AGC, AGO, GG, PAD, ConstraintData, StepForecast
from shields.link import LinkConfig
from shields.watcher import Watcher
from tests.shields.conftest import random_state


def _kernels_run_here() -> bool:
    """numba is installed, and this NumPy's ``einsum`` sums as the kernels do (elsewhere they
    decline every call that depends on it, and NumPy answers: nothing to compare)."""
    if importlib.util.find_spec("numba") is None:
        return False
    from shields import compiled

    return compiled.einsum_order_holds()


pytestmark = pytest.mark.skipif(not _kernels_run_here(),
                                reason="numba not installed, or einsum sums in another order")
MODULE = "shields.compiled"
FIELDS = ("agents", "A", "b", "h", "h_true", "kind", "other", "overflow", "relax")


def _use(monkeypatch: pytest.MonkeyPatch, which: str) -> None:
    """Every world, however small, takes the env's kernels and ``which`` rows ("numpy" or
    "compiled")."""
    from aeroground_env import compiled as env_kernels
    from shields import compiled

    monkeypatch.setattr(kernels, "MIN_ROWS", 0)
    monkeypatch.setattr(kernels, "_decided", [env_kernels])
    monkeypatch.setattr(kernels, "_companions", {MODULE: compiled if which == "compiled"
                                                 else None})


def _bits(x: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(x).view(np.uint8)


def _same_block(got, want) -> None:
    for name in FIELDS:
        g, w = getattr(got, name), getattr(want, name)
        assert g.dtype == w.dtype and g.shape == w.shape, name
        np.testing.assert_array_equal(_bits(g), _bits(w), err_msg=name)


def _counting(monkeypatch: pytest.MonkeyPatch, name: str = "pair_rows") -> list[int]:
    """The calls of the kernel ``name`` of ``shields.compiled`` that answered (did not
    decline), counted."""
    from shields import compiled

    done, real = [], getattr(compiled, name)

    def counted(*args, **kwargs):
        out = real(*args, **kwargs)
        done.append(1)
        return out

    monkeypatch.setattr(compiled, name, counted)
    return done


def _forecast(rng: np.random.Generator, n: int, cfg: EnvConfig) -> StepForecast:
    step = rng.uniform(-1, 1, (n, 3)) * cfg.v_ugv_max * cfg.dt
    step[:, 2] = 0.0
    docked = step + rng.uniform(-1, 1, (n, 3)) * 0.01
    docked[:, 2] = 0.0
    return StepForecast(step, docked, rng.uniform(-1, 1, (n, 3)) * cfg.v_max)


def _blocks(watcher: Watcher, state, data, forecast):
    """The UAVs' and the UGVs' blocks of the data, as the filter builds them (age 0)."""
    age = np.zeros(2 * state.n_pairs)
    rows = watcher.rows(state, data, age, False, forecast)
    return rows.uav, rows.ugv


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
@pytest.mark.parametrize("pairwise", ["shared", "paper"])
@pytest.mark.parametrize(("spread", "landed"), [(1.0, 0.0), (0.25, 0.3), (0.12, 0.6)])
def test_rows_are_numpys_bit_for_bit_on_sampled_states(monkeypatch, model, pairwise, spread,
                                                       landed) -> None:
    """Sampled snapshots, dense and sparse, some UAVs docked, with and without the step's
    forecast: every array of both blocks is NumPy's."""
    rng = np.random.default_rng(zlib.crc32(f"{model}{pairwise}{spread}".encode()))
    cfg = EnvConfig(n_pairs=40, uav_model=model)
    watcher = Watcher(cfg, ShieldConfig(pairwise=pairwise, capacity=12))
    done = _counting(monkeypatch)
    for _ in range(6):
        state = random_state(cfg, rng, spread=spread, landed_share=landed)
        data = watcher.select_data(state)
        for forecast in (None, _forecast(rng, cfg.n_pairs, cfg)):
            _use(monkeypatch, "numpy")
            want = _blocks(watcher, state, data, forecast)
            _use(monkeypatch, "compiled")
            got = _blocks(watcher, state, data, forecast)
            for g, w in zip(got, want, strict=True):
                _same_block(g, w)
    assert len(done) >= 6 * 2 * 2 - 2


def _random_data(rng: np.random.Generator, n: int, slots: int, uav: bool) -> ConstraintData:
    """Constraint data of n pairs with odd values: magnitudes from 1e-9 to 1e6, signed zeros,
    escape speeds of either sign and walls that pin fully, not at all or in part."""
    n2 = 2 * n

    def f(*shape):
        x = rng.normal(size=shape) * rng.choice([1e-9, 1.0, 1e3], size=shape)
        x[rng.random(shape) < 0.1] = -0.0
        x[rng.random(shape) < 0.05] = 0.0
        return x

    count = rng.integers(0, slots + 1, n2)
    kinds = np.array([AA, AGO]) if uav else np.array([GG])
    kind = np.where(np.arange(slots) < count[:, None], rng.choice(kinds, (n2, slots)), PAD)
    if uav:  # the own funnel first, for most
        kind[:, 0] = np.where((count > 0) & (rng.random(n2) < 0.8), AGC, kind[:, 0])
    kind = kind.astype(np.int8)
    other = np.where(kind != PAD, rng.integers(0, n2, (n2, slots)), -1).astype(np.int64)
    escape = f(n2, slots, 3)
    escape[..., 2] = rng.choice([0.0, 1.0, 0.3, -0.0], (n2, slots))
    return ConstraintData(kind, other, f(n2, slots, 3), f(n2, slots, 3),
                          rng.random((n2, slots)) < 0.5, count, rng.integers(0, 3, n2),
                          np.full(n2, slots), np.zeros(n2, dtype=np.int64), np.full(n2, np.inf),
                          escape)


@pytest.mark.parametrize(("uav", "model"), [(True, "kinematic"), (True, "dynamic"),
                                           (False, "kinematic")])
@pytest.mark.parametrize("pairwise", ["shared", "paper"])
def test_rows_are_numpys_bit_for_bit_on_random_data(monkeypatch, uav, model, pairwise) -> None:
    """Data no episode makes (tiny and huge distances and speeds, signed zeros, every split
    weight, everyone at rest, zero distances): the kernels' rows are NumPy's, with and without
    a forecast."""
    rng = np.random.default_rng(zlib.crc32(f"{uav}{model}{pairwise}".encode()))
    n, slots = 60, 7
    cfg = EnvConfig(n_pairs=n, uav_model=model)
    watcher = Watcher(cfg, ShieldConfig(pairwise=pairwise))
    d = 3 if uav else 2
    agents = np.arange(n) if uav else np.arange(n) + n
    done = _counting(monkeypatch)
    for trial in range(4):
        data = _random_data(rng, n, slots, uav)
        own, own_vel = (rng.normal(size=(n, d)) * rng.choice([1e-6, 1.0, 1e3], size=(n, d))
                        for _ in range(2))
        own[rng.random(own.shape) < 0.05] = -0.0
        own_vel[rng.random(own.shape) < 0.1] = -0.0
        if trial == 0:  # at rest, as the others: zero relative velocities (signed zeros)
            own_vel[:] = 0.0
            data = dataclasses.replace(data, vel=np.zeros_like(data.vel))
        if trial == 1:  # some others at the agent's own point: zero distances
            point = data.point.copy()
            same = rng.random((n, slots)) < 0.2
            point[agents[:, None].repeat(slots, 1)[same], np.nonzero(same)[1], :d] = \
                own[np.nonzero(same)[0]]
            data = dataclasses.replace(data, point=point)
        forecast = _forecast(rng, n, cfg) if uav and trial % 2 else None
        blocks = {}
        for which in ("numpy", "compiled"):
            _use(monkeypatch, which)
            blocks[which] = watcher._block(agents, own, own_vel, data, np.zeros(2 * n), False,
                                           forecast, is_uav=uav)
        _same_block(blocks["compiled"], blocks["numpy"])
    assert len(done) == 4


def test_what_the_kernel_does_not_take_is_numpys(monkeypatch) -> None:
    """A custom class-K function, data older than the step, a funnel slot after the first,
    a machine whose ``einsum`` sums in another order: NumPy's rows (the kernel writes none)."""
    from shields import compiled

    rng = np.random.default_rng(3)
    cfg = EnvConfig(n_pairs=30, uav_model="kinematic")
    state = random_state(cfg, rng, spread=0.2)
    done = _counting(monkeypatch)

    def uav_block(watcher, data, age=0):
        return watcher.uav_rows(state, data, np.full(2 * cfg.n_pairs, age), False, None)

    def both(watcher, data, age=0, taken=False):
        blocks = {}
        for which in ("numpy", "compiled"):
            _use(monkeypatch, which)
            before = len(done)
            blocks[which] = uav_block(watcher, data, age)
            assert (len(done) > before) == (taken and which == "compiled")
        _same_block(blocks["compiled"], blocks["numpy"])
        return blocks["numpy"]

    watcher = Watcher(cfg, ShieldConfig())
    data = watcher.select_data(state)
    want = both(watcher, data, taken=True)
    custom = Watcher(cfg, ShieldConfig(class_k=lambda h: 0.5 * h, class_k_slope=0.5))
    both(custom, custom.select_data(state))
    both(watcher, data, age=1)
    moved = data.kind.copy()
    first = np.flatnonzero((moved[: cfg.n_pairs, 0] == AGC) & (data.count[: cfg.n_pairs] > 1))
    assert len(first)
    moved[first[0], [0, 1]] = moved[first[0], [1, 0]]  # the funnel in the second slot
    both(watcher, dataclasses.replace(data, kind=moved))
    monkeypatch.setattr(compiled, "_order", [False])
    _same_block(both(watcher, data), want)
    assert kernels._companions[MODULE] is compiled  # declined, still chosen


CROWD = {"landing_time": 1.0, "cell_size": 2.05, "home_jitter": 0.0}
"""The densest start the env accepts, about (docs/safety.md's crowd campaign)."""


def nominal_commands(monkeypatch: pytest.MonkeyPatch, model: str, which: str,
                     steps: int = 30) -> np.ndarray:
    """The shield's commands (steps, 2N, 3) over a crowded episode of the nominal policy (N = 9,
    :data:`CROWD`) with ``which`` rows ("numpy" or "compiled", :func:`_use`)."""
    from agents import NominalPolicy

    _use(monkeypatch, which)
    env = CBFShield(aeroground_env.parallel_env(n_pairs=9, uav_model=model, **CROWD))
    obs, _ = env.reset(seed=4)
    policy, out = NominalPolicy(env), []
    for _ in range(steps):
        obs, *_ = env.step(policy.act(obs))
        out.append(env.last_report.result.u_safe.copy())
    return np.stack(out)


def _episode(make, steps: int) -> list[np.ndarray]:
    env = make()
    obs, _ = env.reset(seed=2)
    rng = np.random.default_rng(1)
    out = []
    for t in range(steps):
        if not env.agents:
            break
        actions = {a: rng.uniform(-1, 1, env.action_space(a).shape).astype(np.float32)
                   for a in env.agents}
        if t % 3:  # and mostly neighbours head on: into each other and the walls
            actions = {a: np.full_like(u, 0.7 if k % 2 else -0.7)
                       for k, (a, u) in enumerate(actions.items())}
        obs, *_ = env.step(actions)
        report = env.last_report
        out += [np.stack(list(obs.values())), report.result.u_safe, report.h_min]
    return out


@pytest.mark.parametrize("make", [
    lambda: CBFShield(aeroground_env.parallel_env(n_pairs=12, uav_model="kinematic", **CROWD)),
    lambda: CBFShield(aeroground_env.parallel_env(n_pairs=9, uav_model="dynamic", **CROWD)),
    lambda: CBFShield(aeroground_env.parallel_env(n_pairs=8, uav_model="kinematic",
                                                  landing_time=0.5),
                      ShieldConfig(pairwise="paper")),
    lambda: CBFShield(aeroground_env.parallel_env(n_pairs=9, uav_model="dynamic", **CROWD),
                      ShieldConfig(link=LinkConfig(latency=2, loss=0.3))),
    lambda: CBFShield(aeroground_env.parallel_env(n_pairs=9, uav_model="kinematic", **CROWD),
                      ShieldConfig(link=LinkConfig(latency=1, loss=0.2, age_margin=False,
                                                   unsafe_without_age_margin=True))),
], ids=["kinematic-crowd", "quadrotor-crowd", "paper", "quadrotor-late", "kinematic-late-bare"])
def test_shielded_episodes_are_the_same_with_either(monkeypatch, make) -> None:
    _use(monkeypatch, "numpy")
    want = _episode(make, 40)
    done = _counting(monkeypatch)
    _use(monkeypatch, "compiled")
    got = _episode(make, 40)
    assert done and len(got) == len(want)
    for g, w in zip(got, want, strict=True):
        np.testing.assert_array_equal(_bits(g), _bits(w))
    from shields import compiled

    # one signature each, the one load_cached loads: another would be compiled in a step
    signatures = [len(k.signatures) for k in compiled._kernels()]
    assert max(signatures) == 1 and signatures[0] + signatures[1] >= 1, signatures


def test_the_rows_follow_the_env_kernels_and_the_cache(monkeypatch) -> None:
    """NumPy where the env takes NumPy (the companion is not even imported); where the env
    takes its kernels, the companion's cached kernel, or NumPy and a background compilation;
    a companion that does not import is NumPy."""
    from aeroground_env import compiled as env_kernels
    from shields import compiled

    monkeypatch.setattr(kernels, "_decided", [None])
    monkeypatch.setattr(kernels, "_companions", {})
    assert kernels.companion_for(MODULE, 10**6) is None and kernels._companions == {}
    monkeypatch.setattr(kernels, "_decided", [env_kernels])
    assert kernels.companion_for(MODULE, kernels.MIN_ROWS - 1) is None
    started: list[int] = []
    monkeypatch.setattr(compiled, "compile_in_background", lambda: started.append(1))
    for cached in (True, False):
        started.clear()
        monkeypatch.setattr(kernels, "_companions", {})
        monkeypatch.setattr(compiled, "load_cached", lambda cached=cached: cached)
        assert kernels.companion_for(MODULE, 10**6) is (compiled if cached else None)
        assert kernels.companion_for(MODULE, 10**6) is (compiled if cached else None)
        assert started == ([] if cached else [1])  # decided once
    monkeypatch.setattr(kernels, "_companions", {})
    monkeypatch.setitem(sys.modules, "shields.no_such_kernels", None)  # import fails
    assert kernels.companion_for("shields.no_such_kernels", 10**6) is None


def test_a_kernel_that_raises_is_answered_by_numpy(monkeypatch) -> None:
    from shields import compiled

    rng = np.random.default_rng(4)
    cfg = EnvConfig(n_pairs=20, uav_model="kinematic")
    watcher = Watcher(cfg, ShieldConfig())
    state = random_state(cfg, rng, spread=0.3)
    data = watcher.select_data(state)
    _use(monkeypatch, "numpy")
    want = _blocks(watcher, state, data, None)
    _use(monkeypatch, "compiled")

    def broken(*args, **kwargs):
        raise RuntimeError("boom")

    monkeypatch.setattr(compiled, "pair_rows", broken)
    monkeypatch.delenv(kernels.KERNELS_ENV, raising=False)
    with pytest.warns(RuntimeWarning, match="compiled kernels raised RuntimeError"):
        got = _blocks(watcher, state, data, None)
    for g, w in zip(got, want, strict=True):
        _same_block(g, w)
    assert kernels._decided == [None]  # NumPy from then on, the env's kernels too


def test_the_cache_is_filled_in_the_background_and_loaded_without_compiling(
        background_cache) -> None:
    """A fresh numba cache: a process that takes the env's kernels takes NumPy's rows and
    starts their compilation; once it is done, the next process loads the kernels (no
    compilation) and the shielded steps of both models take them (the rows', the packing's,
    the escape speeds') with the signatures the cache holds."""
    force = f"import os; os.environ[{kernels.KERNELS_ENV!r}] = 'compiled'; "
    first, second = background_cache(
        kernels.KERNELS_ENV,
        force + "import aeroground_env.kernels as k, shields.compiled as c; "
        f"print(k.companion_for({MODULE!r}, 10**6) is None); "
        "c._started and c._started[0].wait(timeout=300)",
        force + "import aeroground_env as e, aeroground_env.kernels as k, shields as s, "
        "shields.compiled as c; "
        f"print(k.companion_for({MODULE!r}, 10**6) is c); "
        "xs = [s.CBFShield(e.parallel_env(n_pairs=150, uav_model=m)) for m in ('kinematic', "
        "'dynamic')]; "
        "[(x.reset(seed=0), [x.step({a: x.action_space(a).sample() for a in x.agents}) "
        "for _ in range(3)]) for x in xs]; "
        "print(*[(sum(f._cache_misses.values()), sum(f._cache_hits.values()) > 0, "
        "len(f.signatures)) for f in c._kernels()], len(c._started))")
    assert first == ["True"]
    from shields import compiled

    assert "".join(second) == "True" + "(0,True,1)" * len(compiled._kernels()) + "0", second


@pytest.mark.parametrize("backend", ["compiled", "fast"])
def test_a_small_world_takes_the_kernels_where_its_qp_is_compiled(monkeypatch, backend) -> None:
    """Below the env kernels' size the rows are compiled only where the shield's QP is (numba
    is loaded then), and are NumPy's bits either way."""
    from aeroground_env import compiled as env_kernels
    from shields import compiled

    rng = np.random.default_rng(6)
    cfg = EnvConfig(n_pairs=10, uav_model="kinematic")
    watcher = Watcher(cfg, ShieldConfig(backend=backend))
    state = random_state(cfg, rng, spread=0.3)
    data = watcher.select_data(state)
    _use(monkeypatch, "numpy")
    want = _blocks(watcher, state, data, None)
    monkeypatch.setattr(kernels, "MIN_ROWS", 256)
    monkeypatch.setattr(kernels, "_companions", {MODULE: compiled})
    monkeypatch.setattr(kernels, "_decided", [env_kernels])
    done = _counting(monkeypatch)
    got = _blocks(watcher, state, data, None)
    assert bool(done) == (backend == "compiled")
    for g, w in zip(got, want, strict=True):
        _same_block(g, w)


def _candidates(rng: np.random.Generator, p: int, n_agents: int):
    """Candidate rows with the orders' hard cases: equal urgencies (and -0.0 against 0.0, NaN,
    -inf) within an owner, equal neighbours, owners with none."""
    agent = rng.integers(0, n_agents, p)
    h = rng.choice([0.0, -0.0, 1.0, np.nan, -np.inf, 2.5, np.inf], p)
    h = np.where(rng.random(p) < 0.5, rng.normal(size=p), h)
    other = rng.integers(0, 5, p).astype(np.int64)
    kind = rng.choice([AA, AGO, GG, AGC], p).astype(np.int8)
    point, vel, escape = (rng.normal(size=(p, 3)) for _ in range(3))
    return agent, other, kind, rng.random(p) < 0.5, point, vel, escape, h


@pytest.mark.parametrize(("p", "n_agents"), [(0, 4), (1, 1), (40, 3), (3000, 200), (500, 900)])
def test_pack_is_numpys_bit_for_bit(p, n_agents) -> None:
    """The slots, counts, overflow and dropped rows of ``constraints.pack`` (lexsort's order),
    ties and NaN included, tight and loose limits."""
    from shields import compiled
    from shields.constraints import pack

    rng = np.random.default_rng(p + n_agents)
    for trial in range(3):
        args = _candidates(rng, p, n_agents)
        limit = rng.integers(0, 4 if trial == 0 else 40, n_agents)
        step = 7 if trial < 2 else rng.integers(0, 9, n_agents)
        want, want_dropped = pack(*args, limit, step)
        got, got_dropped = compiled.pack(*args, limit, step)
        np.testing.assert_array_equal(got_dropped, want_dropped)
        assert got_dropped.dtype == want_dropped.dtype
        for field in dataclasses.fields(ConstraintData):
            g, w = getattr(got, field.name), getattr(want, field.name)
            assert g.dtype == w.dtype and g.shape == w.shape, field.name
            np.testing.assert_array_equal(_bits(g), _bits(w), err_msg=field.name)


def test_pack_declines_what_it_does_not_take() -> None:
    """Owners out of range (NumPy's bincount would widen the data), other dtypes, shapes it
    would broadcast: Decline (NumPy's pack answers)."""
    from shields import compiled

    rng = np.random.default_rng(1)
    agent, other, kind, shared, point, vel, escape, h = _candidates(rng, 30, 5)
    limit = np.full(5, 3)
    ok = (agent, other, kind, shared, point, vel, escape, h, limit, 0)
    compiled.pack(*ok)
    bad = [
        (np.where(agent == 0, 5, agent), *ok[1:]),  # an owner beyond the agents
        (*ok[:7], h.astype(np.float32), *ok[8:]),
        (*ok[:2], kind.astype(np.int64), *ok[3:]),
        (*ok[:4], point[:1], *ok[5:]),
        (*ok[:8], limit.astype(float), ok[9]),
    ]
    for args in bad:
        with pytest.raises(compiled.Decline):
            compiled.pack(*args)


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
def test_escape_speeds_are_numpys_bit_for_bit(model) -> None:
    """``split.escape_speeds`` of shared pairs (UAV-UAV, UGV-UGV) on sampled states, docked
    UAVs among them, and with points outside the walls, on them, coincident, or with signed
    zeros."""
    from shields import compiled, split

    rng = np.random.default_rng(5 if model == "dynamic" else 6)
    cfg = EnvConfig(n_pairs=30, uav_model=model)
    watcher = Watcher(cfg, ShieldConfig())
    n = cfg.n_pairs
    for trial in range(6):
        state = random_state(cfg, rng, spread=0.5, landed_share=0.3)
        p = 400
        uav = rng.random(p) < 0.5
        agent = np.where(uav, rng.integers(0, n, p), rng.integers(n, 2 * n, p))
        other = np.where(uav, rng.integers(0, n, p), rng.integers(n, 2 * n, p))
        own = np.where(uav[:, None], state.uav_pos[agent % n],
                       np.column_stack([state.ugv_offset_pos[agent % n], np.zeros(p)]))
        point = np.where(uav[:, None], state.uav_pos[other % n],
                         np.column_stack([state.ugv_offset_pos[other % n], np.zeros(p)]))
        if trial >= 3:  # beyond and on the walls, coincident points, signed zeros
            scale = rng.choice([1.0, 3.0, -1.0], size=(p, 3))
            own = own * np.where(rng.random((p, 3)) < 0.2, scale, 1.0)
            same = rng.random(p) < 0.1
            point[same] = own[same]
            own[rng.random((p, 3)) < 0.05] = -0.0
            own[~uav, 2] = point[~uav, 2] = 0.0
        want = split.escape_speeds(watcher.escape_limits, state, agent, other, own, point)
        got = compiled.escape_speeds(watcher.escape_limits, state, agent, other, own, point)
        np.testing.assert_array_equal(_bits(got), _bits(want))


def _random_pairs(model: str, seed: int, count: int):
    """A Watcher of 40 pairs, a random state and ``count`` random rows (agent, other) of it,
    each a UAV against a UAV or a UGV against a UGV; and the generator, for more draws."""
    rng = np.random.default_rng(seed)
    cfg = EnvConfig(n_pairs=40, uav_model=model)
    state = random_state(cfg, rng, spread=0.2, landed_share=0.2)
    n = cfg.n_pairs
    agent = rng.integers(0, 2 * n, count)
    other = np.where(agent < n, rng.integers(0, n, count), rng.integers(n, 2 * n, count))
    return Watcher(cfg, ShieldConfig()), state, agent, other, rng


def _agent_points(state) -> np.ndarray:
    """(2N, 3) each agent's own point: UAV centres, then UGV offset points at height 0."""
    return np.concatenate([state.uav_pos, np.column_stack([state.ugv_offset_pos,
                                                           np.zeros(state.n_pairs)])])


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
def test_the_watchers_escape_speeds_are_the_mirrors_bits(monkeypatch, model) -> None:
    """``Watcher.escape_speeds`` computes one order of each shared pair and mirrors it, with
    the compiled kernel as with NumPy: the same bits, two UAVs at one point among them (where
    computing both orders would give the other order's zeros another sign)."""
    watcher, state, agent, other, _ = _random_pairs(model, 9, 600)
    agent, other = np.append(agent, 0), np.append(other, 1)  # two UAVs at one point
    agent, other = np.concatenate([agent, other]), np.concatenate([other, agent])  # both orders
    points = _agent_points(state)
    points[1] = points[0]
    own, point = points[agent], points[other]
    out = {}
    for which in ("numpy", "compiled"):
        _use(monkeypatch, which)
        out[which] = watcher.escape_speeds(state, agent, other, own, point)
    np.testing.assert_array_equal(_bits(out["compiled"]), _bits(out["numpy"]))


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
def test_the_shared_rows_escape_speeds_are_numpys_bits_where_they_lie(monkeypatch,
                                                                      model) -> None:
    """``Watcher.shared_escape_speeds`` (the kernel reads the rows a mask marks where they lie,
    the reference gathers them): the bits of :meth:`Watcher.escape_speeds` of the gathered
    rows at the marked rows, zeros elsewhere, with the kernel as with NumPy; both orders of
    pairs split by the mask (a reversed row marked, its first order not), Fortran-ordered
    points, no row marked, every row marked."""
    from shields import compiled

    watcher, state, agent, other, rng = _random_pairs(model, 31, 500)
    agent, other = np.concatenate([agent, other]), np.concatenate([other, agent])
    points = _agent_points(state)
    own, point = points[agent], points[other]
    p = len(agent)
    for shared in (rng.random(p) < 0.6, np.zeros(p, dtype=bool), np.ones(p, dtype=bool)):
        for layout in (np.ascontiguousarray, np.asfortranarray):
            o, q = layout(own), layout(point)
            out = {}
            for which in ("numpy", "compiled"):
                _use(monkeypatch, which)
                out[which] = watcher.shared_escape_speeds(state, agent, other, o, q, shared)
            np.testing.assert_array_equal(_bits(out["compiled"]), _bits(out["numpy"]))
            want = np.zeros((p, 3))
            if shared.any():
                want[shared] = watcher.escape_speeds(state, agent[shared], other[shared],
                                                     own[shared], point[shared])
            np.testing.assert_array_equal(_bits(out["compiled"]), _bits(want))
    with pytest.raises(compiled.Decline):
        compiled.shared_escape_speeds(watcher.escape_limits, state, agent, other, own, point,
                                      shared.astype(np.int8))


def test_the_mirror_is_the_first_row_of_its_pair_with_the_kernel_as_with_numpy(
        monkeypatch) -> None:
    """A pair's first order given several times with other points (no Watcher sends that,
    but the reference says which row a reversed one mirrors: the first by index), reversed
    rows without their pair, a UAV-UGV pair both ways (no mirror: two kinds), a row against
    itself and no rows at all: the kernel's bits are NumPy's, and each reversed row is the
    swap of its pair's first row."""
    from shields import compiled

    rng = np.random.default_rng(21)
    cfg = EnvConfig(n_pairs=6, uav_model="dynamic")
    watcher = Watcher(cfg, ShieldConfig())
    state = random_state(cfg, rng, spread=0.5)
    agent = np.array([0, 0, 1, 2, 1, 7, 8, 0, 6, 3, 3, 11, 9], dtype=np.intp)
    other = np.array([1, 1, 0, 1, 2, 8, 7, 6, 0, 3, 4, 9, 11], dtype=np.intp)
    own, point = rng.uniform(0.5, 4.0, (2, len(agent), 3))
    own[agent >= 6, 2] = point[other >= 6, 2] = 0.0
    out = {}
    for which in ("numpy", "compiled"):
        _use(monkeypatch, which)
        out[which] = watcher.escape_speeds(state, agent, other, own, point)
    np.testing.assert_array_equal(_bits(out["compiled"]), _bits(out["numpy"]))
    got = out["compiled"]
    for reversed_row, first in ((2, 0), (4, 3), (6, 5), (12, 11)):
        np.testing.assert_array_equal(got[reversed_row], got[first][[1, 0, 2]])
    assert not np.array_equal(got[0], got[1])  # other points: the second is its own
    alone = compiled.escape_speeds(watcher.escape_limits, state, agent, other, own, point)
    for row in (1, 7, 8, 9, 10):  # a first order, two kinds both ways, itself, no reverse
        np.testing.assert_array_equal(_bits(got[row]), _bits(alone[row]))
    empty = np.zeros(0, dtype=np.intp)
    assert compiled.pair_escape_speeds(watcher.escape_limits, state, empty, empty,
                                       np.zeros((0, 3)), np.zeros((0, 3))).shape == (0, 3)


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
@pytest.mark.parametrize("prune", [True, False])
def test_the_selection_is_numpys_bit_for_bit(monkeypatch, model, prune) -> None:
    """``Watcher.select_data`` (its candidate rows, escape speeds, urgency and packing compiled)
    on sampled states, dense to sparse, docked UAVs among them, a capacity that drops rows:
    every field of the data is NumPy's."""
    rng = np.random.default_rng(zlib.crc32(f"{model}{prune}".encode()))
    cfg = EnvConfig(n_pairs=40 if prune else 12, uav_model=model)
    done = _counting(monkeypatch)
    calls = _counting(monkeypatch, "candidate_rows")
    for capacity in (None, 11):
        watcher = Watcher(cfg, ShieldConfig(capacity=capacity))
        for spread, landed in ((1.0, 0.0), (0.2, 0.3), (0.1, 0.6)):
            state = random_state(cfg, rng, spread=spread, landed_share=landed)
            out = {}
            for which in ("numpy", "compiled"):
                _use(monkeypatch, which)
                out[which] = watcher.select_data(state, prune=prune)
            for field in dataclasses.fields(ConstraintData):
                g, w = getattr(out["compiled"], field.name), getattr(out["numpy"], field.name)
                assert g.dtype == w.dtype and g.shape == w.shape, field.name
                np.testing.assert_array_equal(_bits(g), _bits(w), err_msg=field.name)
    assert len(calls) == 6 and not done


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
def test_the_flying_uavs_values_are_numpys_bit_for_bit(monkeypatch, model) -> None:
    """``Watcher.uav_values`` (what the infos report after a step; its slots' part compiled,
    ``shields.compiled.slot_values``) on sampled selections, dense to sparse, docked UAVs
    among them, a capacity that drops rows, points on and beyond the radii, NaN points: the
    agents, values and violations of NumPy's; a funnel row out of its first slot declines."""
    from shields import compiled

    rng = np.random.default_rng(41 if model == "dynamic" else 42)
    cfg = EnvConfig(n_pairs=40, uav_model=model)
    real = compiled.slot_values
    calls = _counting(monkeypatch, "slot_values")
    for capacity in (None, 11):
        watcher = Watcher(cfg, ShieldConfig(capacity=capacity))
        for spread, landed in ((1.0, 0.0), (0.2, 0.3), (0.05, 0.6)):
            state = random_state(cfg, rng, spread=spread, landed_share=landed)
            data = watcher.select_data(state)
            if landed > 0.5:  # a slot's point exactly on its row's true radius (h = 0),
                # another on the shield's radius, a NaN one
                flying = np.flatnonzero(~state.landed)
                a, b = flying[np.argsort(data.count[flying])[-2:]]
                point, pos = data.point.copy(), state.uav_pos.copy()
                pos[a, 0] = 0.0  # so that the difference is the radius exactly
                point[a, 1] = pos[a] + [watcher.true_radius[data.kind[a, 1]], 0.0, 0.0]
                point[b, 1] = pos[b] + [watcher.radius[data.kind[b, 1]], 0.0, 0.0]
                point[flying[0], 0, 2] = np.nan
                data = dataclasses.replace(data, point=point)
                state = dataclasses.replace(state, uav_pos=pos)
            out = {}
            for which in ("numpy", "compiled"):
                _use(monkeypatch, which)
                with np.errstate(invalid="ignore"):  # NumPy's minimum of the NaN
                    out[which] = watcher.uav_values(state, data)
            for g, w, name in zip(out["compiled"], out["numpy"], ("agents", "h", "v"),
                                  strict=True):
                assert g.dtype == w.dtype and g.shape == w.shape, name
                np.testing.assert_array_equal(_bits(g), _bits(w), err_msg=name)
    assert len(calls) == 6
    state = random_state(cfg, rng, spread=0.3)
    data = watcher.select_data(state)
    kind = data.kind.copy()
    flying = np.flatnonzero(~state.landed)
    a = flying[np.argmax(data.count[flying])]
    kind[a, 0], kind[a, 1] = kind[a, 1], kind[a, 0]
    moved = dataclasses.replace(data, kind=kind)
    with pytest.raises(compiled.Decline):
        real(watcher, flying, state.uav_pos[flying], moved, np.zeros(len(flying)),
             np.zeros(len(flying), dtype=np.intp))


def test_the_kernels_decline_inputs_they_would_not_take_exactly(monkeypatch) -> None:
    """What an independent review sent the kernels: a funnel slice the block does not have,
    dtypes NumPy would compute in or refuse (float32 points, float counts, integer
    ``shared``), a kind no row has; each declines (NumPy answers) and the kernels stay
    chosen. An unused slot's NaN point does not reach the funnel's lookup."""
    from shields import compiled

    rng = np.random.default_rng(12)
    cfg = EnvConfig(n_pairs=20, uav_model="kinematic")
    watcher = Watcher(cfg, ShieldConfig())
    state = random_state(cfg, rng, spread=0.3)
    data = watcher.select_data(state)
    n = cfg.n_pairs
    agents = np.arange(n)
    own, own_vel = state.uav_pos, state.uav_vel

    def block():
        slots = int(data.count[agents].max())
        return watcher._box_rows(agents, data.overflow[agents], own, own_vel, True, False,
                                 slots)

    out, funnel = block()
    compiled.pair_rows(watcher, agents, own, own_vel, data, None, out, funnel)  # takes it
    bad = [
        dict(funnel=slice(0, 0)),
        dict(funnel=slice(funnel.start, funnel.stop + 1)),
        dict(own=own.astype(np.float32)),
        dict(data=dataclasses.replace(data, count=data.count.astype(float))),
        dict(data=dataclasses.replace(data, shared=data.shared.astype(np.int64) * 2)),
        dict(data=dataclasses.replace(data, vel=data.vel.astype(np.float32))),
    ]
    for change in bad:
        args = dict(watcher=watcher, agents=agents, own=own, own_vel=own_vel, data=data,
                    forecast=None, out=block()[0], funnel=funnel) | change
        with pytest.raises(compiled.Decline):
            compiled.pair_rows(**args)
    kinds = np.full(3, 9, dtype=np.int8)
    with pytest.raises(compiled.Decline):
        compiled.urgency(np.zeros((3, 3)), np.ones((3, 3)), kinds, np.zeros(3, dtype=bool),
                         np.zeros((3, 3)), radius=watcher.radius,
                         other_speed=watcher.other_speed, docked_speed=1.0, kappa=1.0,
                         rate=1.0, dynamic=False, shared_mode=True)
    # a UAV with no slots in use whose first slot still says AGC, at a NaN point
    empty = int(np.flatnonzero(data.count[:n] > 0)[0])
    count, kind, point = data.count.copy(), data.kind.copy(), data.point.copy()
    count[empty], kind[empty, 0], point[empty, 0] = 0, AGC, np.nan
    odd = dataclasses.replace(data, count=count, kind=kind, point=point)
    _use(monkeypatch, "compiled")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no kernel failure, no switch to NumPy
        got = watcher._block(agents, own, own_vel, odd, np.zeros(2 * n), False, None, True)
    assert kernels._companions[MODULE] is compiled and kernels._decided[0] is not None
    _use(monkeypatch, "numpy")
    _same_block(got, watcher._block(agents, own, own_vel, odd, np.zeros(2 * n), False, None,
                                    True))


def test_the_selection_kernels_decline_what_they_would_not_take_exactly() -> None:
    """What a second independent review sent the selection's kernels: Fortran-ordered points
    (``einsum`` sums them in another order), small or unsigned integer indices (NumPy
    overflows or refuses them), lists, (P, 1) shapes, a zero speed limit, a float32 radius,
    one owner with more rows than the insertion sort is for: each declines."""
    from shields import compiled, split

    rng = np.random.default_rng(13)
    cfg = EnvConfig(n_pairs=20, uav_model="dynamic")
    watcher = Watcher(cfg, ShieldConfig())
    state = random_state(cfg, rng, spread=0.3)
    n, p = cfg.n_pairs, 30
    agent = rng.integers(0, n, p)
    other = (agent + 1) % n
    own, point = state.uav_pos[agent], state.uav_pos[other]
    limits = watcher.escape_limits
    compiled.escape_speeds(limits, state, agent, other, own, point)  # takes it
    escape_cases = [
        (agent, other, np.asfortranarray(own), point),
        (agent.astype(np.int8), other, own, point),
        (agent.astype(np.uint64), other, own, point),
        (agent[:, None], other, own, point),
        (list(agent), other, own, point),
    ]
    for args in escape_cases:
        with pytest.raises(compiled.Decline):
            compiled.escape_speeds(limits, state, *args)
    with pytest.raises(compiled.Decline):
        compiled.escape_speeds(dataclasses.replace(limits, v_max=0.0), state, agent, other,
                               own, point)
    kind = np.full(p, AA, dtype=np.int8)
    shared = np.ones(p, dtype=bool)
    escape = split.escape_speeds(limits, state, agent, other, own, point)
    keywords = dict(radius=watcher.radius, other_speed=watcher.other_speed,
                    docked_speed=1.0, kappa=1.0, rate=1.0, dynamic=True, shared_mode=True)
    compiled.urgency(own, point, kind, shared, escape, **keywords)  # takes it
    for args, change in (((np.asfortranarray(own), point, kind), {}),
                         ((own, point, kind[:, None]), {}),
                         ((own, point, kind), {"radius": watcher.radius.astype(np.float32)})):
        with pytest.raises(compiled.Decline):
            compiled.urgency(*args, shared, escape, **(keywords | change))
    i, j = rng.integers(0, 2 * n, p), rng.integers(0, 2 * n, p)
    table = np.zeros((3 * n, 3))
    landed = np.zeros(n, dtype=bool)
    compiled.candidate_rows(i, j, landed, table, table, None)  # takes it
    for args in ((i.astype(np.int8), j), (i.astype(np.uint16), j), (i[:, None], j),
                 (list(i), j)):
        with pytest.raises(compiled.Decline):
            compiled.candidate_rows(*args, landed, table, table, None)
    cand = _candidates(rng, 600, 4)
    limit = np.full(4, 3)
    compiled.pack(*cand, limit, 0)  # takes it
    crowd = (np.zeros(600, dtype=np.intp), *cand[1:])  # 600 rows for one owner
    for args in (((cand[0].astype(np.int8), *cand[1:]), limit),
                 (cand, limit.astype(np.uint64)), (crowd, limit)):
        with pytest.raises(compiled.Decline):
            compiled.pack(*args[0], args[1], 0)
