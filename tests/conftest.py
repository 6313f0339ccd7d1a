"""Shared test settings: headless plotting, and the QP backend "auto" fixed to "fast" so that
every process of the suite (its subprocesses included) solves alike whatever numba's cache
holds (``shields.qp.resolve``; tests/shields/test_qp_auto.py tests the choice itself)."""

import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("AEROGROUND_QP_AUTO", "fast")


ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def background_cache(tmp_path: Path) -> Callable[[str, str, str], tuple[list[str], list[str]]]:
    """Runs a probe, then a check, in two fresh interpreters sharing an empty numba cache with
    ``$VARIABLE`` (the choice to test) unset: (probe's words, check's words). The probe runs
    from another directory (a background compilation must find the package's own tree) and
    must wait for the compilation it starts; the check runs once the cache is filled."""

    def run(variable: str, probe: str, check: str) -> tuple[list[str], list[str]]:
        env = {k: v for k, v in os.environ.items() if k != variable}
        env["PYTHONPATH"] = str(ROOT)
        env["NUMBA_CACHE_DIR"] = str(tmp_path / "cache")
        elsewhere = tmp_path / "elsewhere"
        elsewhere.mkdir()
        first = subprocess.run([sys.executable, "-c", probe], cwd=elsewhere, env=env,
                               text=True, capture_output=True, timeout=400)
        assert first.returncode == 0, first.stderr
        assert any((tmp_path / "cache").iterdir()), "the background compilation wrote nothing"
        second = subprocess.run([sys.executable, "-c", check], cwd=ROOT, env=env, text=True,
                                capture_output=True, timeout=120)
        assert second.returncode == 0, second.stderr
        return first.stdout.split(), second.stdout.split()

    return run
