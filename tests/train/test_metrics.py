"""One metrics schema: ``run --json``, the ``compare`` and ``stress`` CSV files and the training
evaluation report the same figure under the same name, with the same value for the same episode;
and the confidence intervals stay inside a rate's range."""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math

import numpy as np
import pytest

import aeroground_env
from agents.registry import make_policy
from shields import CBFShield, ShieldConfig
from train.cli import main
from train.compare import compare
from train.metrics import FIGURE_NAMES, Estimate, wilson
from train.ppo_eval import evaluate
from train.stress import EPISODE_SCHEMA as STRESS_SCHEMA
from train.stress import StressConfig, run_campaign

SEED = 10_000  # the first seed of a stress campaign
SETTINGS = {"n_pairs": 2, "uav_model": "kinematic", "landing_time": 3.0, "max_cycles": 200}


def _csv_row(path) -> dict[str, str]:
    with open(path) as fh:
        (row,) = list(csv.DictReader(fh))
    return row


@pytest.fixture(scope="module")
def reports(tmp_path_factory) -> dict[str, dict[str, float]]:
    """The nominal policy's episode at seed SEED, shield on, as each command reports it:
    {source: {field: value}} (every numeric field)."""
    tmp = tmp_path_factory.mktemp("schema")
    config = aeroground_env.EnvConfig(**SETTINGS)
    out: dict[str, dict[str, float]] = {}

    argv = ["run", "--pairs", "2", "--uav-model", "kinematic", "--landing-time", "3",
            "--max-cycles", "200", "--seed", str(SEED), "--json"]
    buffer = io.StringIO()
    with contextlib.redirect_stdout(buffer):
        assert main(argv) == 0
    payload = json.loads(buffer.getvalue())
    out["run summary"] = payload["summary"]
    out["run episode"] = payload["episodes"][0]

    compare(config, ShieldConfig(), ["nominal"], [True], episodes=1, seed=SEED,
            episodes_file=tmp / "compare_episodes.csv")
    out["compare csv"] = _csv_row(tmp / "compare_episodes.csv")

    run_campaign(StressConfig(latencies=(0,), losses=(0.0,), policies=("nominal",), pairs=(2,),
                              margins=(True,), uav_models=("kinematic",), seeds=1,
                              max_cycles=200, landing_time=3.0, jobs=1),
                 episodes=tmp / "stress_episodes.csv")
    out["stress csv"] = _csv_row(tmp / "stress_episodes.csv")

    env = CBFShield(aeroground_env.parallel_env(config=config))
    out["training evaluation"] = evaluate(make_policy("nominal", env), config, [SEED]).as_dict()
    return out


def _number(value) -> float:
    return float("nan") if value in (None, "", "nan") else float(value)


def test_every_report_names_its_figures_as_the_schema(reports) -> None:
    stress_values = {name for name, _ in STRESS_SCHEMA.values} - {"steps", "h_floor"}
    assert stress_values <= set(FIGURE_NAMES)
    for source, fields in reports.items():
        if source != "stress csv":
            assert set(FIGURE_NAMES) <= set(fields), (source, set(FIGURE_NAMES) - set(fields))
        # no second name for a figure: the old aliases are gone
        for alias in ("relaxed", "fallback", "watchdog", "relaxed_share", "fallback_share",
                      "watchdog_share", "collisions_total"):
            assert alias not in fields, (source, alias)


def test_the_same_episode_gives_the_same_figures_everywhere(reports) -> None:
    reference = reports["run episode"]
    assert _number(reference["landing_rate"]) == 1.0  # the nominal controller lands both
    for source, fields in reports.items():
        for name in FIGURE_NAMES:
            if name not in fields:
                continue
            a, b = _number(reference[name]), _number(fields[name])
            assert (math.isnan(a) and math.isnan(b)) or a == pytest.approx(b, rel=1e-9), (
                source, name, a, b)


def test_intervals_stay_inside_the_range_of_a_rate() -> None:
    # all episodes landed every UAV: the Student t interval was [1, 1]; Wilson's is below 1
    est = Estimate.of([1.0] * 5, trials=[3] * 5)
    assert est.mean == 1.0 and 0.7 < est.low < 1.0 and est.high == 1.0
    # rare events: never below 0
    est = Estimate.of([0.0, 0.0, 0.0, 0.02])
    assert 0.0 <= est.low <= est.mean <= est.high <= 0.02
    low, high = wilson(0, 10)
    assert low == 0.0 and 0.2 < high < 0.35  # the textbook value is 0.278
    assert wilson(5, 10) == pytest.approx((0.2366, 0.7634), abs=1e-4)
    for trials in (3, 5, 6, 15, 50, 1000):  # the ends are exact (compare printed 5.55e-15)
        assert wilson(0, trials)[0] == 0.0 and wilson(trials, trials)[1] == 1.0
    assert Estimate.of([0.0] * 5, trials=[3] * 5).text(percent=True).startswith("0% [0, ")
    # one episode: a mean without an interval; no episode: nothing
    assert np.isnan(Estimate.of([0.3]).low) and Estimate.of([float("nan")]).n == 0
