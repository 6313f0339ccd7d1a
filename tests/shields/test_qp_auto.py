"""The default QP backend "auto": compiled where numba's cache has the kernel, else fast with
the kernel compiled in the background, decided once per process, never a compilation in a step."""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

import pytest

import shields.qp as qp
from shields import ShieldConfig

ROOT = Path(__file__).resolve().parents[2]
HAS_NUMBA = importlib.util.find_spec("numba") is not None


@pytest.fixture
def undecided(monkeypatch: pytest.MonkeyPatch) -> None:
    """A process that has not decided yet, with no $AEROGROUND_QP_AUTO."""
    monkeypatch.setattr(qp, "_auto", [])
    monkeypatch.delenv(qp.AUTO_ENV, raising=False)


def test_auto_is_the_default_and_other_backends_stand_for_themselves() -> None:
    assert ShieldConfig().backend == "auto" and "auto" in qp.BACKENDS
    for name in ("fast", "compiled", "clarabel", "cvxpy"):
        assert qp.resolve(name) == name


def test_the_environment_variable_fixes_the_choice(undecided, monkeypatch) -> None:
    monkeypatch.setenv(qp.AUTO_ENV, "fast")
    assert qp.resolve("auto") == "fast"
    monkeypatch.setenv(qp.AUTO_ENV, "compiled")
    assert qp.resolve("auto") == "fast"  # decided once per process
    monkeypatch.setattr(qp, "_auto", [])
    monkeypatch.setenv(qp.AUTO_ENV, "numba")
    with pytest.raises(ValueError, match="AEROGROUND_QP_AUTO must be 'fast' or 'compiled'"):
        qp.resolve("auto")


def test_without_numba_auto_is_fast(undecided, monkeypatch) -> None:
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "numba" else real(name, *a))
    assert qp.resolve("auto") == "fast"
    monkeypatch.setattr(qp, "_auto", [])
    monkeypatch.setenv(qp.AUTO_ENV, "compiled")
    with pytest.raises(ValueError, match="needs numba"):
        qp.resolve("auto")


@pytest.mark.skipif(not HAS_NUMBA, reason="numba not installed")
@pytest.mark.parametrize("cached", [True, False])
def test_with_numba_auto_takes_the_cached_kernel_or_compiles_it_aside(
        undecided, monkeypatch, cached: bool) -> None:
    from shields.qp import compiled

    started = []
    monkeypatch.setattr(compiled, "load_cached", lambda: cached)
    monkeypatch.setattr(compiled, "compile_in_background", lambda: started.append(1))
    assert qp.resolve("auto") == ("compiled" if cached else "fast")
    assert started == ([] if cached else [1])
    assert os.environ[qp.AUTO_ENV] == qp.resolve("auto")  # what worker processes inherit


@pytest.mark.skipif(not HAS_NUMBA, reason="numba not installed")
def test_the_cache_is_filled_in_the_background_and_loaded_without_compiling(
        background_cache) -> None:
    """A fresh numba cache: the first process takes fast and starts the compilation; once it
    is done, the next process loads the kernel (no compilation) and takes compiled."""
    first, second = background_cache(
        qp.AUTO_ENV,
        "import shields.qp as qp, shields.qp.compiled as c; print(qp.resolve('auto')); "
        "c._started and c._started[0].wait(timeout=300)",
        "import shields.qp as qp, shields.qp.compiled as c; print(qp.resolve('auto')); "
        "print(sum(c._solve_batch._cache_misses.values()), len(c._started))")
    assert first == ["fast"]
    assert second == ["compiled", "0", "0"]
