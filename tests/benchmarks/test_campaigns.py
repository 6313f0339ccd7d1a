"""The benchmark and fault-campaign commands run end to end on tiny settings (no timing is
asserted: speed lives in the benchmark's output, not in tests)."""

from __future__ import annotations

import csv
import json

import pytest

from benchmarks.bench import growth_exponent
from train.cli import main


def test_stress_campaign_writes_every_cell(tmp_path, capsys) -> None:
    out = tmp_path / "stress"
    code = main(["stress", "--latency", "0,3", "--loss", "0,0.3", "--policies", "adversarial",
                 "--pairs", "2", "--seeds", "1", "--max-cycles", "40", "--jobs", "1",
                 "--out", str(out), "--json"])
    assert code == 0
    payload = json.loads(capsys.readouterr().out)
    assert len(payload["cells"]) == 2 * 2 * 2  # latency x loss x margin on/off
    with (out / "stress_cells.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 8 and {"collisions", "safety_rate", "h_p1", "age_max"} <= set(rows[0])
    ideal = [r for r in rows if r["latency"] == "0" and r["loss"] == "0.0"]
    assert all(r["age_max"] == "0" for r in ideal)
    late = [r for r in rows if r["latency"] == "3"]
    assert all(int(r["age_max"]) >= 3 for r in late)
    assert (out / "stress_heatmap.png").stat().st_size > 10_000
    assert "| margin |" in (out / "stress_summary.md").read_text()
    from train.stress import read_cells

    again = read_cells(out / "stress_cells.csv")
    assert [c.collisions for c in again] == [int(r["collisions"]) for r in rows]
    assert all(isinstance(c.margin, bool) for c in again)


def test_bench_runs_and_reports_the_targets(capsys) -> None:
    assert main(["bench", "--pairs", "2,10,20", "--models", "kinematic", "--steps", "3",
                 "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert [r["pairs"] for r in result["rows"]] == [2, 10, 20]
    assert result["rows"][0]["cvxpy_us_per_agent"] > 0 and result["mpe"][0]["mpe_ms"] > 0
    assert "shield_growth_exponent_kinematic" in result["derived"]


def test_growth_exponent() -> None:
    assert abs(growth_exponent([10, 100, 1000], [1.0, 10.0, 100.0]) - 1.0) < 1e-9
    assert abs(growth_exponent([10, 100], [1.0, 100.0]) - 2.0) < 1e-9


def test_campaign_bad_arguments(capsys) -> None:
    for argv, message in ((["stress", "--loss", "0,1.5"], "link.loss"),
                          (["stress", "--pairs", "0"], "--pairs"),
                          (["stress", "--latency", "x"], "integers"),
                          (["bench", "--models", "jet"], "jet")):
        try:
            code = main(argv)
        except SystemExit as exit_:
            code = exit_.code
        assert code == 2
        assert message in capsys.readouterr().err


def test_mpe_peer_tells_a_missing_module_from_a_changed_api(monkeypatch) -> None:
    import importlib.util

    import benchmarks.bench as bench

    assert bench.mpe_simple_spread() is not None  # the bench extra is installed by `make test`
    monkeypatch.setattr(bench, "MPE_SPREAD", "simple_spread_v99")
    with pytest.raises(RuntimeError, match="API changed"):
        bench.mpe_simple_spread()
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "mpe2" else real(name, *a))
    assert bench.mpe_simple_spread() is None
