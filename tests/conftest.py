"""Shared test settings: headless plotting, and the QP backend "auto" fixed to "fast" so that
every process of the suite (its subprocesses included) solves alike whatever numba's cache
holds (``shields.qp.resolve``; tests/shields/test_qp_auto.py tests the choice itself)."""

import os

os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("AEROGROUND_QP_AUTO", "fast")
