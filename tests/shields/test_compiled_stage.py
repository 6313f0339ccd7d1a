"""The stage's bounds compiled (shields.compiled.stage_bounds) give NumPy's bits
(shields.filter.stage_bounds): on the blocks of sampled states and on random blocks with the
special values a bound can take; what the kernel does not take is NumPy's."""

from __future__ import annotations

import zlib

import numpy as np
import pytest

from aeroground_env import EnvConfig, kernels
from shields import ShieldConfig
from shields.constraints import BOX, PAD, RowBlock
from shields.filter import _n_box, stage_bounds
from shields.watcher import Watcher
from tests.shields.conftest import random_state
from tests.shields.test_compiled_rows import _bits, _kernels_run_here, nominal_commands

pytestmark = pytest.mark.skipif(not _kernels_run_here(),
                                reason="numba not installed, or einsum sums in another order")

SPECIAL = np.array([0.0, -0.0, 1e-300, -1e-300, 1e-12, -1e-12, 0.5, -0.5, 3.0, -3.0, 1e300,
                    -1e300, np.inf, -np.inf, np.nan])


def _same(block: RowBlock, n_box: int, speed: float, cap: np.ndarray,
          backup: np.ndarray) -> None:
    from shields import compiled

    with np.errstate(divide="ignore", invalid="ignore"):  # walls of sign 0 or NaN bounds
        want = stage_bounds(block, n_box, speed, cap, backup)
    got = compiled.stage_bounds(block, n_box, speed, cap, backup)
    for name, g, w in zip(("lo", "hi", "held"), got, want, strict=True):
        assert g.shape == w.shape == (len(cap), 3) and g.dtype == w.dtype, name
        # NaN's sign and payload are IEEE's to choose: compared as NaN
        nan = np.isnan(w)
        np.testing.assert_array_equal(np.isnan(g), nan, err_msg=name)
        np.testing.assert_array_equal(_bits(np.where(nan, 0.0, g)), _bits(np.where(nan, 0.0, w)),
                                      err_msg=name)


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
@pytest.mark.parametrize(("spread", "landed"), [(1.0, 0.0), (0.25, 0.3), (0.12, 0.6)])
def test_the_bounds_are_numpys_on_sampled_states(model: str, spread: float,
                                                 landed: float) -> None:
    """Both kinds' blocks of sampled states (near walls, crowded, docked UAVs), with caps from
    none to zero and backups inside and outside the speed box."""
    rng = np.random.default_rng(zlib.crc32(f"{model}{spread}".encode()))
    cfg = EnvConfig(n_pairs=40, uav_model=model)
    watcher = Watcher(cfg, ShieldConfig(capacity=12))
    for _ in range(6):
        state = random_state(cfg, rng, spread=spread, landed_share=landed)
        data = watcher.select_data(state)
        rows = watcher.rows(state, data, np.zeros(2 * cfg.n_pairs), False, None)
        for block, speed in ((rows.uav, cfg.v_max), (rows.ugv, cfg.v_ugv_max)):
            m = len(block.agents)
            cap = np.where(rng.random(m) < 0.5, np.inf, rng.uniform(0, 2 * speed, m))
            cap[rng.random(m) < 0.1] = 0.0
            backup = rng.normal(scale=speed, size=(m, 3))
            _same(block, _n_box(block), float(speed), cap, backup)


def _random_block(rng: np.random.Generator, m: int, d: int, n_box: int,
                  pairs: int) -> RowBlock:
    """Box rows (one nonzero entry each, the same for every agent; axes may repeat) and pair
    rows, values among the special ones."""
    c = n_box + pairs
    a = rng.normal(size=(m, c, d))
    axis = rng.integers(0, d, n_box)
    sign = rng.choice(SPECIAL[[6, 7, 8, 9, 12, 13, 1]], n_box)
    a[:, :n_box] = 0.0
    a[:, np.arange(n_box), axis] = sign
    b = np.where(rng.random((m, c)) < 0.5, rng.choice(SPECIAL, (m, c)),
                 rng.normal(scale=2.0, size=(m, c)))
    kind = np.full((m, c), PAD, dtype=np.int8)
    kind[:, :n_box] = BOX
    return RowBlock(np.arange(m), a, b, np.zeros((m, c)), np.zeros((m, c)), kind,
                    np.full((m, c), -1, dtype=np.int64), np.zeros(m, dtype=np.int64),
                    np.ones((m, c)))


@pytest.mark.parametrize("d", [2, 3])
def test_the_bounds_are_numpys_on_random_blocks(d: int) -> None:
    """Random blocks: walls on every axis and side, several on one axis (the tightest wins),
    signs of any size, bounds and caps among 0, -0.0, tiny, huge, infinite and NaN, speeds
    of any size, backups beyond and on the speed box; and blocks without agents or walls."""
    rng = np.random.default_rng(d)
    for _ in range(400):
        m, n_box = int(rng.integers(0, 7)), int(rng.integers(0, 8))
        n_box = n_box if m else 0
        block = _random_block(rng, m, d, n_box, int(rng.integers(0, 3)))
        speed = float(rng.choice([0.25, 1.0, 3.0, 1e-9, 1e9]))
        cap = np.where(rng.random(m) < 0.4, rng.choice(SPECIAL, m), rng.uniform(0, 2, m))
        backup = np.where(rng.random((m, 3)) < 0.3, rng.choice(SPECIAL, (m, 3)),
                          rng.normal(scale=speed, size=(m, 3)))
        backup[rng.random((m, 3)) < 0.1] = speed  # on the box
        _same(block, n_box, speed, cap, backup)


def test_what_the_bounds_kernel_does_not_take_is_declined() -> None:
    from shields import compiled

    rng = np.random.default_rng(0)
    block = _random_block(rng, 4, 3, 5, 2)
    cap, backup = np.full(4, np.inf), np.zeros((4, 3))
    args = {"block": block, "n_box": 5, "speed": 1.0, "cap": cap, "backup": backup}
    bad = [
        {"cap": cap.astype(np.float32)}, {"cap": np.full(5, np.inf)}, {"cap": list(cap)},
        {"backup": backup[:, :2]}, {"backup": backup.astype(int)}, {"n_box": 8},
        {"n_box": -1}, {"n_box": np.int64(5)}, {"speed": True}, {"speed": np.array([1.0])},
        {"block": RowBlock(block.agents, block.A.astype(np.float32), *(
            getattr(block, f) for f in ("b", "h", "h_true", "kind", "other", "overflow",
                                        "relax")))},
        {"block": _random_block(rng, 4, 1, 1, 0)},
    ]
    for change in bad:
        with pytest.raises(compiled.Decline):
            compiled.stage_bounds(**{**args, **change})


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
def test_the_filter_takes_the_kernel_where_the_rows_kernels_run(monkeypatch, model) -> None:
    """The shield's stages use the compiled bounds where the shield's kernels run (every
    stage of an episode: both kinds, each step), NumPy's where they do not; the episodes'
    commands are the same bits."""
    from shields import compiled

    calls, real = [], compiled.stage_bounds

    def counted(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(compiled, "stage_bounds", counted)
    commands = {}
    for which in ("numpy", "compiled"):
        calls.clear()
        commands[which] = nominal_commands(monkeypatch, model, which)
        assert len(calls) == (0 if which == "numpy" else 60)
    np.testing.assert_array_equal(_bits(commands["numpy"]), _bits(commands["compiled"]))
    assert kernels.MIN_ROWS == 0
