"""The checkpoint-selection rule (``python -m train.selection``) on hand-made episode CSVs."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from train.selection import candidates, choose, main

COLUMNS = ("policy", "shield", "seed", "n_pairs", "landing_rate", "time_to_land",
           "tracking_error", "collisions", "violations", "intervention_mean")


def _write(path: Path, n: int, episodes: dict[str, list[tuple[float, float, float]]],
           **overrides: float) -> Path:
    """A compare CSV at N = n: per policy, (time, tracking, intervention) of seeds 0, 1, ...;
    ``overrides`` (column=value) set on the first episode of every non-nominal policy."""
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, COLUMNS)
        w.writeheader()
        for policy, rows in episodes.items():
            for seed, (t, track, inter) in enumerate(rows):
                row = {"policy": policy, "shield": "True", "seed": seed, "n_pairs": n,
                       "landing_rate": 1.0, "time_to_land": t, "tracking_error": track,
                       "collisions": 0.0, "violations": 0.0, "intervention_mean": inter}
                if policy != "nominal" and seed == 0:
                    row.update(overrides)
                w.writerow(row)
                w.writerow({**row, "shield": "False", "collisions": 5.0})  # ignored
    return path


NOMINAL = [(4.0, 0.01, 0.05), (4.0, 0.10, 0.05), (4.0, 0.01, 0.05), (4.0, 0.01, 0.05)]


def test_the_steady_candidate_beats_a_larger_but_noisy_margin(tmp_path: Path) -> None:
    # "noisy" tracks within 1.2x on average, all of it from one seed; "steady" is 1.4x on every
    # seed: the noisy one has the larger margin, the steady one the larger bound
    noisy = [(3.0, 0.001, 0.03), (3.0, 0.1594, 0.03), (3.0, 0.001, 0.03), (3.0, 0.001, 0.03)]
    steady = [(3.0, 0.014, 0.03), (3.0, 0.14, 0.03), (3.0, 0.014, 0.03), (3.0, 0.014, 0.03)]
    path = _write(tmp_path / "n3.csv", 3, {"nominal": NOMINAL, "noisy": noisy, "steady": steady})
    pool = {c.policy: c for c in candidates([path])}
    assert pool["noisy"].margin > pool["steady"].margin
    assert pool["noisy"].bound < pool["steady"].bound
    assert pool["noisy"].judged[0].ratios[1] == pytest.approx(0.1624 / 0.13)
    assert choose(list(pool.values())).policy == "steady"


@pytest.mark.parametrize("override", [{"landing_rate": 2 / 3}, {"collisions": 1.0},
                                      {"violations": 3.0}])
def test_an_absolute_bar_missed_in_one_episode_refuses(tmp_path: Path, override) -> None:
    good = [(3.8, 0.01, 0.04)] * 4
    path = _write(tmp_path / "n3.csv", 3, {"nominal": NOMINAL, "a": good}, **override)
    (a,) = candidates([path])
    assert not a.meets and min(a.judged[0].margins) > 0
    assert choose([a]) is None


def test_a_bar_missed_at_one_n_refuses_and_every_n_counts(tmp_path: Path) -> None:
    good, slow = [(3.8, 0.01, 0.04)] * 4, [(4.1, 0.01, 0.04)] * 4
    n3 = _write(tmp_path / "n3.csv", 3, {"nominal": NOMINAL, "a": good, "b": good})
    n10 = _write(tmp_path / "n10.csv", 10, {"nominal": NOMINAL, "a": slow, "b": good})
    pool = {c.policy: c for c in candidates([n3, n10])}
    assert [j.n_pairs for j in pool["a"].judged] == [3, 10]
    assert not pool["a"].meets and pool["b"].meets
    assert pool["a"].judged[1].margins[0] == pytest.approx(1 - 4.1 / 4.0)
    assert choose(list(pool.values())).policy == "b"


def test_refusals_name_the_file_or_the_policy(tmp_path: Path) -> None:
    good = [(3.8, 0.01, 0.04)] * 4
    no_nominal = _write(tmp_path / "a.csv", 3, {"a": good})
    with pytest.raises(ValueError, match="no 'nominal' episodes"):
        candidates([no_nominal])
    short = _write(tmp_path / "b.csv", 3, {"nominal": NOMINAL, "a": good[:3]})
    with pytest.raises(ValueError, match="a at N = 3: seeds"):
        candidates([short])
    unlanded = [(float("nan"), 0.01, 0.05), *NOMINAL[1:]]
    with pytest.raises(ValueError, match=r"nominal's time_to_land at N = 3, seed 0, is nan"):
        candidates([_write(tmp_path / "e.csv", 3, {"nominal": unlanded, "a": good})])
    n3 = _write(tmp_path / "c.csv", 3, {"nominal": NOMINAL, "a": good, "b": good})
    n10 = _write(tmp_path / "d.csv", 10, {"nominal": NOMINAL, "a": good})
    with pytest.raises(ValueError, match=r"N = 10\) has no episodes of \['b'\]"):
        candidates([n3, n10])


def test_cli_prints_the_choice_and_fails_without_one(tmp_path: Path, capsys) -> None:
    good, slow = [(3.8, 0.01, 0.04)] * 4, [(4.1, 0.01, 0.04)] * 4
    path = _write(tmp_path / "n3.csv", 3, {"nominal": NOMINAL, "good": good, "slow": slow})
    assert main([str(path), "--resamples", "200"]) == 0
    out = capsys.readouterr().out
    assert "chosen: good" in out and "slow  N = 3 (4 episodes)" in out
    assert main([str(_write(tmp_path / "s.csv", 3, {"nominal": NOMINAL, "slow": slow}))]) == 1
    with pytest.raises(SystemExit):
        main([str(tmp_path / "missing.csv")])
    assert "missing.csv" in capsys.readouterr().err
