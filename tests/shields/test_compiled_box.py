"""A block's box rows compiled (shields.compiled.box_rows) give NumPy's bits
(``Watcher.write_box_rows``): at the agents of sampled states and at random points and
velocities with the special values they can take, on both UAV models and both kinds; what the
kernel does not take is NumPy's."""

from __future__ import annotations

import dataclasses
import zlib

import numpy as np
import pytest

from aeroground_env import EnvConfig
from shields import ShieldConfig
from shields.barriers import BoxBarrier
from shields.constraints import RowBlock
from shields.watcher import Watcher
from tests.shields.conftest import random_state
from tests.shields.test_compiled_rows import _bits, _kernels_run_here, nominal_commands

pytestmark = pytest.mark.skipif(not _kernels_run_here(),
                                reason="numba not installed, or einsum sums in another order")

SPECIAL = np.array([0.0, -0.0, 1e-300, -1e-300, 0.5, -0.5, 3.0, -3.0, 1e300, -1e300, np.inf,
                    -np.inf, np.nan])
FIELDS = ("A", "b", "h", "h_true", "kind", "other", "relax")


def _blank(m: int, columns: int, d: int) -> RowBlock:
    """A block as ``Watcher._box_rows`` allocates it, before its box rows."""
    return RowBlock(np.arange(m), np.zeros((m, columns, d)), np.zeros((m, columns)),
                    np.zeros((m, columns)), np.zeros((m, columns)),
                    np.zeros((m, columns), dtype=np.int8), np.full((m, columns), -1, np.int64),
                    np.zeros(m, dtype=np.intp), np.ones((m, columns)))


def _same(watcher: Watcher, own: np.ndarray, vel: np.ndarray, is_uav: bool,
          second_order: bool, columns: int = 12) -> None:
    from shields import compiled

    m, d = own.shape
    want, got = _blank(m, columns, d), _blank(m, columns, d)
    with np.errstate(invalid="ignore", over="ignore"):  # inf - inf, 1e300 products
        watcher.write_box_rows(own, vel, is_uav, second_order, want)
    assert compiled.box_rows(watcher, own, vel, is_uav, second_order, got) is got
    for name in FIELDS:
        w, g = getattr(want, name), getattr(got, name)
        if w.dtype != np.float64:
            np.testing.assert_array_equal(g, w, err_msg=name)
            continue
        nan = np.isnan(w)  # NaN's sign and payload are IEEE's to choose: compared as NaN
        np.testing.assert_array_equal(np.isnan(g), nan, err_msg=name)
        np.testing.assert_array_equal(_bits(np.where(nan, 0.0, g)), _bits(np.where(nan, 0.0, w)),
                                      err_msg=name)


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
@pytest.mark.parametrize("spread", [1.0, 0.25])
def test_the_box_rows_are_numpys_on_sampled_states(model: str, spread: float) -> None:
    """Every UAV's and UGV's box rows at sampled states (near the walls, the ceiling and the
    floor, crowded), the quadrotor's UAVs in both orders of rows."""
    rng = np.random.default_rng(zlib.crc32(f"{model}{spread}".encode()))
    cfg = EnvConfig(n_pairs=40, uav_model=model)
    watcher = Watcher(cfg, ShieldConfig())
    for _ in range(6):
        state = random_state(cfg, rng, spread=spread, landed_share=0.3)
        _same(watcher, state.uav_pos, state.uav_vel, True, watcher.dynamic)
        _same(watcher, state.ugv_offset_pos, state.ugv_offset_vel, False, False)


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
@pytest.mark.parametrize("is_uav", [True, False])
def test_the_box_rows_are_numpys_at_special_values(model: str, is_uav: bool) -> None:
    """Points and velocities among 0, -0.0, tiny, huge, infinite and NaN, blocks without
    agents, walls through the origin and a ceiling at infinity."""
    rng = np.random.default_rng(zlib.crc32(f"{model}{is_uav}".encode()))
    watcher = Watcher(EnvConfig(n_pairs=4, uav_model=model), ShieldConfig())
    d = 3 if is_uav else 2
    for _ in range(200):
        m = int(rng.integers(0, 9))
        own = np.where(rng.random((m, d)) < 0.4, rng.choice(SPECIAL, (m, d)),
                       rng.uniform(-2.0, 12.0, (m, d)))
        vel = np.where(rng.random((m, d)) < 0.5, rng.choice(SPECIAL, (m, d)),
                       rng.normal(size=(m, d)))
        for second_order in (False, True):
            _same(watcher, own, vel, is_uav, second_order)
    # walls through the origin (x = -0.0 on one is h = -0.0) and a ceiling at infinity (fewer
    # box rows): rooms no config makes, for the bits of any box
    for lower, upper in (([0.0, -0.0, 0.0], [0.0, 4.0, -0.0]), ([0.5, 0.5, 0.5], [4, 4, np.inf])):
        walls = BoxBarrier.make(lower[:d], upper[:d])
        if is_uav:
            watcher.uav_box, watcher._uav_box_true = walls, np.full(len(walls.keep), 0.1)
        else:
            watcher.ugv_box, watcher._ugv_box_true = walls, np.full(len(walls.keep), 0.1)
        for _ in range(50):
            own = rng.choice(np.array([0.0, -0.0, 0.5, 4.0, 1e-300, -1e-300, np.inf]), (6, d))
            vel = rng.choice(SPECIAL, (6, d))
            for second_order in (False, True):
                _same(watcher, own, vel, is_uav, second_order)


def test_what_the_box_kernel_does_not_take_is_declined() -> None:
    from shields import compiled

    watcher = Watcher(EnvConfig(n_pairs=4), ShieldConfig())
    own, vel = np.zeros((4, 3)), np.zeros((4, 3))
    args = {"watcher": watcher, "own": own, "vel": vel, "is_uav": True, "out": _blank(4, 8, 3)}
    narrow = _blank(4, 5, 3)  # fewer columns than box rows
    fortran = dataclasses.replace(_blank(4, 8, 3), b=np.asfortranarray(np.zeros((4, 8))))
    bad = [
        {"own": own.astype(np.float32)}, {"own": own[:, :2]}, {"vel": vel[:3]},
        {"vel": vel.astype(int)}, {"out": narrow}, {"out": fortran}, {"out": _blank(3, 8, 3)},
        {"out": _blank(4, 8, 2)}, {"is_uav": False},
        {"watcher": Watcher(EnvConfig(n_pairs=4), ShieldConfig(
            class_k=lambda h: 2.0 * h, class_k_slope=2.0))},
    ]
    for change in bad:
        call = {**args, **change}
        with pytest.raises(compiled.Decline):
            compiled.box_rows(call["watcher"], call["own"], call["vel"], call["is_uav"], False,
                              call["out"])


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
def test_the_watcher_takes_the_box_kernel_where_the_rows_kernels_run(monkeypatch,
                                                                     model) -> None:
    """The blocks' box rows are the kernel's where the shield's kernels run (both kinds, every
    step), NumPy's where they do not; the episodes' commands are the same bits."""
    from shields import compiled

    calls, real = [], compiled.box_rows

    def counted(*args, **kwargs):
        calls.append(args[3])  # is_uav
        return real(*args, **kwargs)

    monkeypatch.setattr(compiled, "box_rows", counted)
    commands = {}
    for which in ("numpy", "compiled"):
        calls.clear()
        commands[which] = nominal_commands(monkeypatch, model, which)
        if which == "numpy":
            assert not calls
        else:  # each step: the filter's UAV block and the Watcher's UGV block at least
            assert calls.count(True) >= 30 and calls.count(False) >= 30
    np.testing.assert_array_equal(_bits(commands["numpy"]), _bits(commands["compiled"]))
