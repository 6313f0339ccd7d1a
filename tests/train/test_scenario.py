"""The paper's scenario end to end: the nominal controller really lands, and the CLI works."""

from __future__ import annotations

import json

import numpy as np
import pytest

import aeroground_env
from agents import NominalPolicy
from shields import CBFShield, ShieldConfig
from train.cli import main
from train.rollout import run_episode


@pytest.mark.parametrize(("n", "model", "seed"), [(4, "dynamic", 0), (10, "kinematic", 1),
                                                  (6, "dynamic", 2)])
def test_nominal_policy_lands_every_uav_safely(n: int, model: str, seed: int) -> None:
    """A VMAS-style behaviour test: all UAVs touch down on their moving UGVs, no collision."""
    env = CBFShield(aeroground_env.parallel_env(n_pairs=n, uav_model=model, landing_time=8.0))
    m = run_episode(env, NominalPolicy(env), seed)
    assert m.landed == n
    assert sum(m.collisions.values()) == 0 and sum(m.violations.values()) == 0
    assert m.time_to_land < 10.0
    # the UGVs kept moving while the UAVs landed on them
    speeds = np.linalg.norm(env.unwrapped.world_state().ugv_vel, axis=1)
    assert speeds.mean() > 0.05


def test_nominal_tracks_its_tasks_before_the_signal() -> None:
    env = CBFShield(aeroground_env.parallel_env(n_pairs=4, landing_time=30.0, max_cycles=300))
    m = run_episode(env, NominalPolicy(env), 0)
    assert m.tracking_error < 0.15 and m.landed == 0


def test_without_the_shield_the_crossing_paths_collide() -> None:
    hits = 0
    for seed in range(3):
        env = CBFShield(aeroground_env.parallel_env(n_pairs=10, uav_model="kinematic"),
                        ShieldConfig(enabled=False))
        hits += sum(run_episode(env, NominalPolicy(env), seed).collisions.values())
    assert hits > 0


def test_cli_run_json_record_and_plots(tmp_path, capsys) -> None:
    gif, plots = tmp_path / "demo.gif", tmp_path / "plots"
    code = main(["run", "--pairs", "2", "--uav-model", "kinematic", "--landing-time", "3",
                 "--max-cycles", "160", "--record", str(gif), "--record-every", "8",
                 "--plots", str(plots), "--json"])
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    summary = out["summary"]
    assert summary["landed"] == 2 and summary["collisions_by_kind"]["AA"] == 0
    assert set(summary["statuses"]) == {"optimal", "relaxed", "fallback"}
    assert gif.stat().st_size > 10_000 and gif.read_bytes()[:3] == b"GIF"
    names = {p.name for p in plots.iterdir()}
    assert names == {"h_min.png", "intervention.png", "active_rows.png", "landing_3d.png"}


def test_cli_table_output(capsys) -> None:
    assert main(["run", "--pairs", "2", "--uav-model", "kinematic", "--max-cycles", "20",
                 "--policy", "random", "--shield", "off"]) == 0
    out = capsys.readouterr().out
    for label in ("UAVs landed", "collisions (events)", "intervention", "QP statuses"):
        assert label in out


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["run", "--pairs", "0"], "--pairs"),
        (["run", "--shield", "maybe"], "'on' or 'off'"),
        (["run", "--uav-model", "jet"], "--uav-model"),
        (["run", "--policy", "genius"], "unknown policy"),
        (["run", "--policy", "missing.zip"], "no PPO checkpoint"),
        (["run", "--landing-time", "-3"], "landing_time"),
        (["run", "--record", "movie.avi", "--max-cycles", "2"], ".gif or .mp4"),
        (["compare", "--policies", "nominal,genius"], "--policies"),
        (["compare", "--policies", "nominal,nominal:k_land_z=0"], "k_land_z must be a finite"),
        (["run", "--policy", "nominal:gain=2"], "name one of"),
        (["train", "--pretrain-gains", "clearance=x"], "pretrain_gains must be NAME=VALUE"),
        (["fly"], "invalid choice"),
    ],
)
def test_cli_bad_input_is_one_line_and_exit_2(argv, message, capsys) -> None:
    try:
        code = main(argv)
    except SystemExit as exit_:
        code = exit_.code
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert message in err and "Traceback" not in err and len(err.splitlines()) == 1


def test_policy_lists_take_the_nominal_controller_with_other_gains() -> None:
    from train.cli import policy_list

    spec = "nominal:clearance=0.45:clearance_radius=1.0"
    assert policy_list(f"nominal,{spec},ppo") == ("nominal", spec, "ppo")
    with pytest.raises(Exception, match="nominal:NAME=VALUE"):
        policy_list("nominal:")


def test_compare_produces_every_row(tmp_path, capsys) -> None:
    code = main(["compare", "--pairs", "2", "--episodes", "2", "--policies", "nominal,random",
                 "--uav-model", "kinematic", "--landing-time", "3", "--max-cycles", "240",
                 "--out", str(tmp_path), "--json"])
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    settings = [(r["policy"], r["shield"]) for r in out["rows"]]
    assert settings == [("nominal", True), ("nominal", False), ("random", True),
                        ("random", False)]
    for row in out["rows"]:
        for key in ("landing_rate", "collisions", "violations", "intervention_mean",
                    "relaxed_rate", "fallback_rate", "tracking_error", "return_per_agent"):
            assert row[key]["n"] == 2 and row[key]["mean"] is not None
        for key in ("landing_rate", "intervened_share", "relaxed_rate"):  # rates: inside [0, 1]
            est = row[key]
            assert 0.0 <= est["low"] <= est["mean"] <= est["high"] <= 1.0, (row["policy"], key)
    assert out["rows"][0]["landing_rate"]["mean"] == 1.0
    table = (tmp_path / "compare.md").read_text()
    assert table.count("\n") == 12 and "% [" in table
    assert (tmp_path / "compare.png").stat().st_size > 10_000


def test_every_subcommand_has_help_and_json() -> None:
    from train.cli import build_parser

    parser = build_parser()
    for command in ("run", "train", "compare", "bench", "stress"):
        args = parser.parse_args([command, "--json"])
        assert args.json is True and args.command == command


@pytest.mark.parametrize("command", [None, "run", "train", "compare", "bench", "stress"])
def test_every_help_renders(command: str | None, capsys) -> None:
    """``aeroground --help`` and each subcommand's help (argparse %-formats help strings)."""
    argv = ["--help"] if command is None else [command, "--help"]
    with pytest.raises(SystemExit) as exit_:
        main(argv)
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: aeroground") and (command is None or command in out)


def test_attacks_subcommand_runs_the_red_team_campaign(tmp_path, capsys) -> None:
    with pytest.raises(SystemExit) as exit_:
        main(["attacks", "--help"])
    assert exit_.value.code == 0 and "--attacks" in capsys.readouterr().out
    code = main(["attacks", "--models", "kinematic", "--pairs", "1", "--seeds", "1", "--attacks",
                 "dive_own_stand_pre", "--max-cycles", "30", "--jobs", "1", "--out",
                 str(tmp_path)])
    assert code == 0  # no contact, crossing or exception
    assert (tmp_path / "attacks.csv").read_text().count("\n") == 2  # header + one episode
