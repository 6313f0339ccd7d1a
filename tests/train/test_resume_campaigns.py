"""Campaigns that lose nothing: one row per episode as it completes, ``--resume`` after a signal
or a kill gives the uninterrupted run's tables, ``--engine ray`` the process pool's, and a bad
episode file is a one-line error naming the file and the line (about 60 s on 2 cores)."""

from __future__ import annotations

import csv
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from train.campaign import CampaignFileError, EpisodeLog, Schema
from train.cli import main

ROOT = Path(__file__).parents[2]
GRID = ["stress", "--latency", "0,3", "--loss", "0,0.3", "--policies", "adversarial",
        "--pairs", "2", "--seeds", "2", "--max-cycles", "60"]
EPISODES = 2 * 2 * 2 * 2  # latency x loss x margin x seeds


def _rows(path: Path) -> list[str]:
    return path.read_text().splitlines()


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The uninterrupted campaign, in this process."""
    out = tmp_path_factory.mktemp("reference")
    assert main([*GRID, "--jobs", "1", "--out", str(out)]) == 0
    return out


def test_every_episode_is_a_row_and_the_cells_come_from_them(reference) -> None:
    from train.stress import EPISODE_SCHEMA, EPISODES_FILE, cells_from_rows, read_cells

    lines = _rows(reference / EPISODES_FILE)
    assert lines[0].split(",") == EPISODE_SCHEMA.names and len(lines) == 1 + EPISODES
    log = EpisodeLog(reference / EPISODES_FILE, EPISODE_SCHEMA,
                     {"jitter": 1, "max_cycles": 60, "landing_time": 7.5, "max_age": None},
                     resume=True)
    cells = [c for c in read_cells(reference / "stress_cells.csv")]
    keys = [(c.uav_model, c.pairs, c.policy, c.margin, c.latency, c.loss) for c in cells]
    rows = log.rows((*k, seed) for k in keys for seed in (10_000, 10_001))
    assert cells_from_rows(keys, rows, 2) == cells
    log.close()


def test_sigint_then_resume_gives_the_uninterrupted_tables(reference, tmp_path) -> None:
    out = tmp_path / "stress"
    episodes = out / "stress_episodes.csv"
    argv = [sys.executable, "-m", "train.cli", *GRID, "--jobs", "1", "--out", str(out)]
    process = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               text=True)
    start = time.monotonic()
    while process.poll() is None and time.monotonic() - start < 120:
        if episodes.is_file() and len(_rows(episodes)) >= 1 + 3:
            break
        time.sleep(0.05)
    process.send_signal(signal.SIGINT)
    _, err = process.communicate(timeout=120)
    assert process.returncode == 128 + signal.SIGINT, err
    assert "stopped by SIGINT" in err and str(episodes) in err and "Traceback" not in err
    kept = len(_rows(episodes)) - 1
    assert 3 <= kept < EPISODES
    assert not (out / "stress_cells.csv").exists()

    assert main([*GRID, "--jobs", "2", "--out", str(out), "--resume"]) == 0
    assert (out / "stress_cells.csv").read_text() == (reference / "stress_cells.csv").read_text()
    assert sorted(_rows(episodes)) == sorted(_rows(reference / "stress_episodes.csv"))


def test_resume_after_a_kill_mid_file(reference, tmp_path, capsys) -> None:
    out = Path(shutil.copytree(reference, tmp_path / "stress"))
    episodes = out / "stress_episodes.csv"
    lines = _rows(episodes)
    episodes.write_text("\n".join(lines[:5]) + "\n" + lines[5][:30])  # killed while writing
    assert main([*GRID, "--out", str(out), "--resume"]) == 2
    err = capsys.readouterr().err
    assert str(episodes) in err and "line 6 is incomplete" in err
    assert len(err.strip().splitlines()) == 1

    episodes.write_text("\n".join(lines[:5]) + "\n")  # the half line deleted, as told
    (out / "stress_cells.csv").unlink()
    assert main([*GRID, "--out", str(out), "--resume", "--jobs", "1"]) == 0
    assert (out / "stress_cells.csv").read_text() == (reference / "stress_cells.csv").read_text()


def test_bad_episode_files_name_the_file_and_the_fault(reference, tmp_path, capsys) -> None:
    out = Path(shutil.copytree(reference, tmp_path / "stress"))
    episodes = out / "stress_episodes.csv"
    lines = _rows(episodes)
    cases = {
        "other settings": (lines, ["--max-cycles", "50"], "max_cycles 60 (this run 50)"),
        "another header": (["a,b,c", "1,2,3"], [], "the header is"),
        "a bad value": ([lines[0], lines[1].replace("adversarial,True", "adversarial,yes")], [],
                        "line 2, column 'margin'"),
        "a repeated episode": ([lines[0], lines[1], lines[1]], [], "repeats the episode"),
    }
    for name, (content, extra, message) in cases.items():
        episodes.write_text("\n".join(content) + "\n")
        assert main([*GRID, *extra, "--out", str(out), "--resume"]) == 2, name
        err = capsys.readouterr().err
        assert str(episodes) in err and message in err, (name, err)
    episodes.unlink()
    assert main([*GRID, "--out", str(out), "--resume"]) == 2
    assert "nothing to resume" in capsys.readouterr().err


def test_ray_engine_gives_the_process_pool_csv(reference, tmp_path) -> None:
    pytest.importorskip("ray")
    pool, ray = tmp_path / "pool", tmp_path / "ray"
    assert main([*GRID, "--jobs", "2", "--out", str(pool)]) == 0
    assert main([*GRID, "--jobs", "2", "--engine", "ray", "--out", str(ray)]) == 0
    expected = (reference / "stress_cells.csv").read_text()
    assert (pool / "stress_cells.csv").read_text() == expected
    assert (ray / "stress_cells.csv").read_text() == expected


def test_compare_resumes_to_the_same_tables(tmp_path, capsys) -> None:
    argv = ["compare", "--pairs", "2", "--uav-model", "kinematic", "--max-cycles", "40",
            "--episodes", "3", "--policies", "nominal,random"]
    full, part = tmp_path / "full", tmp_path / "part"
    assert main([*argv, "--out", str(full)]) == 0
    lines = _rows(full / "compare_episodes.csv")
    assert len(lines) == 1 + 2 * 2 * 3
    part.mkdir()
    (part / "compare_episodes.csv").write_text("\n".join(lines[:1] + lines[4:9]) + "\n")
    assert main([*argv, "--out", str(part), "--resume", "--jobs", "2"]) == 0
    assert (part / "compare.csv").read_text() == (full / "compare.csv").read_text()
    capsys.readouterr()


def test_run_log_resumes_to_the_same_summary(tmp_path, capsys) -> None:
    log = tmp_path / "run.csv"
    argv = ["run", "--pairs", "2", "--uav-model", "kinematic", "--max-cycles", "40",
            "--policy", "random", "--log", str(log)]
    assert main([*argv, "--episodes", "2"]) == 0
    capsys.readouterr()
    assert main([*argv, "--episodes", "4", "--resume"]) == 0
    resumed = capsys.readouterr().out
    assert len(_rows(log)) == 1 + 4
    assert main([*argv, "--episodes", "4"]) == 0  # from scratch (the file is started anew)
    assert capsys.readouterr().out.splitlines()[:6] == resumed.splitlines()[:6]
    with log.open() as fh:
        assert [int(r["seed"]) for r in csv.DictReader(fh)] == [0, 1, 2, 3]
    assert main(["run", "--resume"]) == 2
    assert "--resume needs --log" in capsys.readouterr().err


def test_floats_and_lists_read_back_bit_for_bit(tmp_path) -> None:
    schema = Schema(key=(("k", "int"),), fixed=(("s", "str"),),
                    values=(("x", "float"), ("b", "bool"), ("h", "json")))
    path = tmp_path / "e.csv"
    with EpisodeLog(path, schema, {"s": "a,b"}) as log:
        written = log.append({"k": 1, "x": 0.1 + 0.2, "b": False,
                              "h": [1e-300, float("inf"), -0.0]})
    with EpisodeLog(path, schema, {"s": "a,b"}, resume=True) as log:
        assert log.rows([(1,)]) == [written] and written["x"] == 0.1 + 0.2
        assert (2,) not in log and log.missing([(1,), (2,)]) == [(2,)]
    with pytest.raises(CampaignFileError, match="other settings"):
        EpisodeLog(path, schema, {"s": "other"}, resume=True)
