"""Stopping and resuming training: a signal in a subprocess, then ``--resume`` to the same total,
the same TensorBoard run and the same result file; bad resume files are one-line errors that name
the file.

One interrupted SB3 run (2 pairs, 3000 agent-steps, rollouts of 256) serves the tests, about 10 s
on 2 cores; the RLlib test (two Ray starts) about 60 s.
"""

from __future__ import annotations

import json
import math
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("supersuit")

from agents import PPOPolicy
from train.cli import _check_resume_alone, build_parser, main
from train.ppo import resume
from train.resume import STATE_FILE

TOTAL, ROLLOUT = 3000, 2 * 2 * 2 * 32  # n_envs x 2N x n_steps
TRAIN = [sys.executable, "-m", "train.cli", "train", "--pairs", "2", "--uav-model", "kinematic",
         "--n-envs", "2", "--n-steps", "32", "--batch-size", "64", "--n-epochs", "2",
         "--max-cycles", "60", "--timesteps", str(TOTAL), "--eval-episodes", "0",
         "--checkpoint-every", "0", "--progress-bar", "off", "--tensorboard", "on"]


def _interrupt(argv: list[str], ready: callable, timeout: float = 600.0
               ) -> subprocess.CompletedProcess:
    """Start ``argv``, send SIGINT once ``ready()`` is true, and wait for it to exit."""
    process = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               cwd=Path(__file__).parents[2])
    start = time.monotonic()
    while not ready() and process.poll() is None and time.monotonic() - start < timeout:
        time.sleep(0.1)
    process.send_signal(signal.SIGINT)
    out, err = process.communicate(timeout=timeout)
    return subprocess.CompletedProcess(argv, process.returncode, out, err)


def _tensorboard_grew(out: Path) -> bool:
    return any(f.stat().st_size > 300 for f in (out / "tb").rglob("events.out.tfevents.*"))


@pytest.fixture(scope="module")
def stopped(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, subprocess.CompletedProcess]:
    """A run stopped by SIGINT after its first logged update (a pristine copy is kept)."""
    out = tmp_path_factory.mktemp("ppo") / "run"
    done = _interrupt([*TRAIN, "--out", str(out)], lambda: _tensorboard_grew(out))
    pristine = out.with_name("pristine")
    shutil.copytree(out, pristine)
    return pristine, done


def _copy(stopped: tuple[Path, subprocess.CompletedProcess], tmp_path: Path) -> Path:
    return Path(shutil.copytree(stopped[0], tmp_path / "run"))


def test_sigint_saves_a_resume_point_and_resume_reaches_the_total(stopped, tmp_path) -> None:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    _, done = stopped
    assert done.returncode == 128 + signal.SIGINT, done.stderr
    message = done.stderr.strip().splitlines()[-1]
    assert "stopped by SIGINT" in message and "--resume" in message and "Traceback" not in (
        done.stderr)
    out = _copy(stopped, tmp_path)
    state = json.loads((out / "resume" / STATE_FILE).read_text())
    assert 0 < state["done"] < TOTAL and state["done"] % ROLLOUT == 0  # after a whole update
    checkpoint = out / "checkpoints" / f"ppo_{state['done']}_steps.zip"
    assert str(checkpoint.name) in message and checkpoint.is_file()

    result = resume(out, progress_bar=False)
    assert result.timesteps == math.ceil(TOTAL / ROLLOUT) * ROLLOUT  # as an uninterrupted run
    assert result.resumed_at == (state["done"],)
    assert result.episodes > state["progress"]["stats"]["episodes"]  # the counts go on
    saved = json.loads((out / "train_result.json").read_text())
    assert saved["timesteps"] == result.timesteps and saved["resumed_at"] == [state["done"]]
    assert checkpoint.name in {Path(p).name for p in saved["checkpoints"]}

    policy = PPOPolicy.load(result.model_path)
    import aeroground_env
    from shields import CBFShield

    env = CBFShield(aeroground_env.parallel_env(n_pairs=2, uav_model="kinematic"))
    obs, _ = env.reset(seed=0)
    assert set(policy.act(obs)) == set(obs)
    assert set(PPOPolicy.load(checkpoint).act(obs)) == set(obs)

    runs = sorted(p.name for p in (out / "tb").iterdir())
    assert runs == ["ppo_1"]  # one TensorBoard run, continued
    steps = []
    for events in (out / "tb" / "ppo_1").glob("events.out.tfevents.*"):
        accumulator = EventAccumulator(str(events))
        accumulator.Reload()
        steps += [e.step for e in accumulator.Scalars("aeroground/collisions/total")]
    assert max(steps) >= TOTAL and min(steps) <= state["done"]

    assert main(["train", "--resume", str(out)]) == 2  # complete: nothing to resume


def _resume_error(out: Path, capsys: pytest.CaptureFixture[str]) -> str:
    assert main(["train", "--resume", str(out), "--progress-bar", "off"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    return err


def test_a_truncated_model_zip_is_named(stopped, tmp_path, capsys) -> None:
    out = _copy(stopped, tmp_path)
    model = next((out / "resume").glob("model_*.zip"))
    model.write_bytes(model.read_bytes()[: model.stat().st_size // 2])
    err = _resume_error(out, capsys)
    assert model.name in err and "truncated or corrupt" in err


def test_a_state_of_another_version_or_truncated_is_named(stopped, tmp_path, capsys) -> None:
    out = _copy(stopped, tmp_path)
    path = out / "resume" / STATE_FILE
    state = json.loads(path.read_text())
    path.write_text(json.dumps({**state, "version": 99}))
    err = _resume_error(out, capsys)
    assert STATE_FILE in err and "version 99" in err
    path.write_text(json.dumps(state)[:40])
    err = _resume_error(out, capsys)
    assert STATE_FILE in err and "not valid JSON" in err
    shutil.rmtree(out / "resume")
    assert "nothing to resume" in _resume_error(out, capsys)


def test_resume_refuses_other_settings(stopped, tmp_path, capsys) -> None:
    out = _copy(stopped, tmp_path)
    assert main(["train", "--resume", str(out), "--timesteps", "99"]) == 2
    assert "drop --timesteps" in capsys.readouterr().err
    saved = json.loads((out / "resume" / STATE_FILE).read_text())["config"]
    default_pairs = vars(build_parser().parse_args(["train"]))["pairs"]
    other = default_pairs if saved["pairs"] != default_pairs else default_pairs + 1
    # a value equal to the parser's default but not to the saved run's is refused too
    assert main(["train", "--resume", str(out), "--pairs", str(other)]) == 2
    err = capsys.readouterr().err
    assert f"drop --pairs (saved: {saved['pairs']})" in err
    args = build_parser().parse_args(argv := ["train", "--resume", str(out), "--pairs",
                                              str(saved["pairs"]), "--uav-model",
                                              saved["uav_model"]])
    args.argv = argv
    _check_resume_alone(args)  # the saved values themselves are no change
    assert main(["train", "--engine", "rllib", "--resume", str(out)]) == 2
    assert "'sb3' engine" in capsys.readouterr().err


def test_rllib_sigint_then_resume_runs_every_iteration(tmp_path) -> None:
    pytest.importorskip("ray.rllib")
    out = tmp_path / "rllib"
    argv = [sys.executable, "-m", "train.cli", "train", "--engine", "rllib", "--pairs", "2",
            "--uav-model", "kinematic", "--iterations", "4", "--train-batch-size", "90",
            "--env-runners", "1", "--max-cycles", "45", "--landing-time", "0",
            "--landing-time-jitter", "0", "--residual", "0", "--checkpoint-every", "0",
            "--out", str(out)]
    # Ray's start and the first iteration take ~30 s here, minutes on a loaded machine
    done = _interrupt(argv, lambda: _tensorboard_grew(out), timeout=600.0)
    assert done.returncode == 128 + signal.SIGINT, done.stderr[-2000:]
    state = json.loads((out / "resume" / STATE_FILE).read_text())
    assert 1 <= state["done"] < 4 and (out / state["files"]["algo"]).is_dir()
    resumed = subprocess.run([sys.executable, "-m", "train.cli", "train", "--engine", "rllib",
                              "--resume", str(out), "--json"], capture_output=True, text=True,
                             cwd=Path(__file__).parents[2], timeout=300)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    result = json.loads(resumed.stdout)
    assert result["iterations"] == 4 and [h["iteration"] for h in result["history"]] == [
        1, 2, 3, 4]
    assert json.loads((out / "resume" / STATE_FILE).read_text())["complete"] is True
