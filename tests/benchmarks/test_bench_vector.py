"""The vector-env benchmark runs end to end on tiny settings (no timing is asserted)."""

from __future__ import annotations

import json

from benchmarks import vector
from train.cli import main


def test_the_vmas_peer_rows_and_ratio(monkeypatch) -> None:
    """With VMAS (faked here: it is an optional peer) each B >= 8 gets a row beside the same N
    and model, and the ratio line names the shielded vector_env's rate over it."""

    class FakeVmas(vector._Timer):
        def __init__(self, copies, agents, max_cycles, seed):
            super().__init__(None, copies, False, seed)
            self.slots = copies * agents

        def step(self):
            return 1e-3, self.slots

        def close(self):
            pass

    monkeypatch.setattr(vector, "vmas_installed", lambda: True)
    monkeypatch.setattr(vector, "_VmasTimer", FakeVmas)
    cfg = vector.VectorBenchConfig(pairs=(1,), models=("kinematic",), batches=(8,),
                                   per_copy=(), copies=2, seconds=0.02, rounds=1, warmup=1,
                                   max_cycles=4, memory=False)
    result = vector.run(cfg)
    peer = [r for r in result["rows"] if r["path"] == vector.VMAS_PATH]
    assert [(r["copies"], r["slots"]) for r in peer] == [(8, 16)]
    (ratio,) = result["vs_vmas"]
    shielded = next(r for r in result["rows"] if r["path"] == "vector_env" and r["shield"])
    assert ratio["ratio"] == shielded["agent_steps_per_s"] / peer[0]["agent_steps_per_s"]
    assert "N=1 kin B=8:" in vector.table(result).splitlines()[-1]


def test_vector_bench_rows_ratios_and_acceptance(monkeypatch) -> None:
    monkeypatch.setattr(vector, "vmas_installed", lambda: False)
    cfg = vector.VectorBenchConfig(pairs=(1,), models=("kinematic",), batches=(1, 2),
                                   per_copy=(2,), copies=2, seconds=0.02, rounds=1, warmup=1,
                                   max_cycles=4, memory=False)  # resets inside the timed steps
    result = vector.run(cfg)
    rows = result["rows"]
    assert [(r["path"], r["copies"], r["shield"]) for r in rows] == [
        (path, b, on) for on in (True, False) for path, b in
        (("supersuit", 2), ("pettingzoo", 1), ("per-copy", 2), ("vector_env", 1),
         ("vector_env", 2))]
    for r in rows:
        assert r["agent_steps_per_s"] > 0 and r["slots"] == 2 * r["copies"]
        timed = r["shield"] and r["path"] != "vector_env"  # built from CBFShield objects
        assert (r["overhead_us_per_copy_step"] is not None) == timed
        if r["path"] == "supersuit":
            assert r["vs_supersuit"] == 1.0
        if r["path"] == "vector_env":
            assert r["impl"] == ("ShieldedVecEnv" if r["shield"] else "BatchedVecEnv")
    acc = result["acceptance"]
    assert acc["pairs"] == 1 and acc["batch"] == 2 and acc["met"] is None  # not at N = 3
    assert set(acc["ratios"]) == {"kinematic"}
    text = vector.table(result)
    assert text.splitlines()[-2].startswith("vector_env B=2 vs SuperSuit path, N=1, shield on:")
    assert text.splitlines()[-1].startswith("vector_env vs VMAS simple_spread: not ")
    assert "n/a" in text


def test_bench_vector_only_prints_the_ratio(capsys) -> None:
    argv = ["bench", "--vector-only", "--quick", "--models", "kinematic", "--vector-pairs", "1",
            "--vector-batches", "1", "--vector-seconds", "0.01"]
    assert main([*argv, "--json"]) == 0
    payload = json.loads(capsys.readouterr().out)
    assert set(payload) == {"vector"} and payload["vector"]["acceptance"]["batch"] == 1
    assert main(argv) == 0
    assert "vector_env B=1 vs SuperSuit path, N=1, shield on:" in capsys.readouterr().out
    assert main(["bench", "--vector-only", "--vector-batches", "0"]) == 2


def test_each_row_gets_its_peak_memory_from_a_fresh_process(monkeypatch) -> None:
    """The peak-memory column: one fresh interpreter per row, at least what its imports alone
    take (the floor line under the table)."""
    monkeypatch.setattr(vector, "vmas_installed", lambda: False)
    cfg = vector.VectorBenchConfig(pairs=(1,), models=("kinematic",), batches=(2,), per_copy=(),
                                   copies=2, shield=(True,), seconds=0.02, rounds=1, warmup=1,
                                   max_cycles=4, memory_steps=3)
    result = vector.run(cfg)
    floor = result["imports_peak_mb"]
    assert floor["vmas"] is None and floor["ours"] > 20
    assert [r["path"] for r in result["rows"]] == ["supersuit", "pettingzoo", "vector_env"]
    for r in result["rows"]:
        assert r["peak_mb"] >= 0.9 * floor["ours"]
    text = vector.table(result)
    assert "peak MB" in text.splitlines()[0] and "its imports alone" in text
