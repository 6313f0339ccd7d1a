"""The speed bench's measurement runs end to end on a tiny configuration (its figures are
timings: only their presence and signs are checked here; speed lives in the bench itself)."""

from __future__ import annotations

import importlib.util
import math

import pytest

from benchmarks.bench import (
    PEAK_SETTINGS,
    BenchConfig,
    _measure,
    _measure_crowd,
    crowd_kwargs,
    derived,
    peak_in_fresh_interpreter,
    table,
)


def test_measure_gives_every_figure_on_a_tiny_configuration() -> None:
    cfg = BenchConfig(pairs=(2,), models=("kinematic",), steps=4, warmup=2, sample=2,
                      slow_steps=1)
    row = _measure((2, "kinematic", cfg))
    assert row["pairs"] == 2 and row["agents"] == 4
    for key in ("env_ms", "shielded_ms", "watcher_ms", "fast_ms", "clarabel_us_per_agent",
                "cvxpy_us_per_agent", "agent_steps_per_s", "peak_mb"):
        assert row[key] > 0, key
    for key in ("whole_shield_us_per_agent", "whole_compiled_us_per_agent",
                "whole_full_us_per_agent"):  # differences of medians: any sign, but a number
        assert isinstance(row[key], float) and (math.isfinite(row[key]) or math.isnan(row[key]))
    assert math.isfinite(row["whole_full_us_per_agent"])
    for key in ("summary_infos_us_per_agent", "full_infos_us_per_agent", "whole_off_us_per_agent"):
        assert math.isfinite(row[key]), key
    assert derived([row], []) == {}  # no N = 1000 or 50 row: no targets


def test_peak_memory_of_each_setting_comes_from_a_fresh_interpreter() -> None:
    """Each of the bare env, the ``fast`` and the ``compiled`` shield is stepped in a new
    interpreter of its own, whose peak resident memory is the figure (nan: compiled without
    numba); the shield's process holds at least the bare env's modules and arrays."""
    import importlib.util

    cfg = BenchConfig(pairs=(2,), models=("kinematic",), steps=2, warmup=1)
    peaks = {s: peak_in_fresh_interpreter(2, "kinematic", s, cfg) for s in PEAK_SETTINGS}
    has_numba = importlib.util.find_spec("numba") is not None
    assert 0 < peaks["env"] <= peaks["fast"]
    assert (peaks["compiled"] > peaks["fast"]) if has_numba else math.isnan(peaks["compiled"]), (
        peaks, has_numba)


def test_bench_outside_a_checkout_is_a_one_line_error(monkeypatch, capsys) -> None:
    """The speed benchmarks are not installed: ``aeroground bench`` from an install without the
    checkout says where they are instead of failing on an import."""
    import train.cli

    monkeypatch.setattr(train.cli, "__file__", "/nowhere/site-packages/train/cli.py")
    assert train.cli.main(["bench", "--quick"]) == 2
    assert "source checkout" in capsys.readouterr().err


def _target_lines(figures: dict, **result: object) -> dict[str, str]:
    """The target lines of ``table`` for derived ``figures`` (and ``result`` keys), by label."""
    text = table({"rows": [], "mpe": [], "derived": figures,
                  "config": {"sample": 24, "slow_steps": 4},
                  "machine": {"cpu": "x", "cores": 2, "python": "3", "numpy": "2",
                              "scipy": "1"}, **result})
    return {ln.split("  ")[1]: ln for ln in text.splitlines() if ln.startswith("  ")}


def test_the_speed_issues_figures_are_the_default_backends() -> None:
    """The targets of the speed issue read the column of what "auto" stood for: compiled where
    it did (and measured), fast otherwise; the table says met or NOT met."""
    rows = [{"model": m, "pairs": n, "agents": 2 * n, "env_ms": 7.5, "shielded_ms": 12.0,
             "whole_shield_us_per_agent": 2.5, "whole_compiled_us_per_agent": c,
             "fast_us_per_agent": 0.5, "compiled_us_per_agent": 0.1, "shield_us_per_agent": 1.0,
             "whole_full_us_per_agent": 4.0, "whole_off_us_per_agent": 2.0,
             "summary_infos_us_per_agent": 0.4, "peak_mb": 90.0,
             **{f"peak_mb_{setting}": 90.0 for setting in PEAK_SETTINGS}}
            for m in ("kinematic", "dynamic") for n, c in ((10, 80.0), (1000, 0.9))]
    compiled = derived(rows, [], "compiled")
    assert compiled["whole_default_us_per_agent_dynamic_N1000"] == 0.9
    assert compiled["qp_default_us_per_agent_kinematic_N1000"] == 0.1
    fast = derived(rows, [], "fast")
    assert fast["whole_default_us_per_agent_dynamic_N1000"] == 2.5
    assert fast["qp_default_us_per_agent_kinematic_N1000"] == 0.5
    rows[1]["whole_compiled_us_per_agent"] = math.nan  # compiled not measured: fast's
    assert derived(rows, [], "compiled")["whole_default_us_per_agent_kinematic_N1000"] == 2.5
    line = _target_lines(compiled, auto_backend="compiled")
    assert line["whole shield, default backend, us per agent, N = 1000 (dynamic)"].endswith(
        "0.90  (target <= 1: met)")
    assert line["the bare env's step, ms, N = 1000 (kinematic)"].endswith(
        "7.50  (target <= 4: NOT met)")
    text = table({"rows": [], "mpe": [], "derived": {}, "config": {"sample": 24, "slow_steps": 4},
                  "machine": {"cpu": "x", "cores": 2, "python": "3", "numpy": "2", "scipy": "1"},
                  "env_kernels": "numpy"})
    assert "the env's kernels (worlds of >= 256 agents): numpy here" in text


def test_env_step_script_times_both_models_of_a_checkout(capsys) -> None:
    import json
    from pathlib import Path

    from benchmarks import env_step

    env_step.main([str(Path(env_step.__file__).resolve().parents[1]), "2"])
    out = json.loads(capsys.readouterr().out)
    assert out["pairs"] == 2 and set(out["ms"]) == {"kinematic", "dynamic"}
    assert all(v > 0 for v in out["ms"].values())


def test_env_gc_script_times_both_models_with_and_without_the_collector(capsys) -> None:
    import json
    from pathlib import Path

    from benchmarks import env_gc

    env_gc.main([str(Path(env_gc.__file__).resolve().parents[1]), "2", "5"])
    out = json.loads(capsys.readouterr().out)
    assert out["pairs"] == 2 and set(out["ms"]) == {"kinematic", "dynamic"}
    for model in out["ms"].values():
        for figures in (model["collector"], model["frozen"]):
            assert 0 < figures["median"] <= figures["max"] and figures["mean"] <= figures["max"]


def test_env_parts_script_times_each_part_of_a_step(capsys) -> None:
    import json

    from benchmarks import env_parts

    env_parts.main(["3", "dynamic"])
    out = json.loads(capsys.readouterr().out)
    assert out["pairs"] == 3 and out["model"] == "dynamic"
    parts = ("stack", "advance", "sense", "rewards", "dicts", "infos")
    assert all(out["ms"][k] > 0 for k in (*parts, "step", "dicts only", "env.step"))
    assert sum(out["ms"][k] for k in parts) <= out["ms"]["step"] * 1.5  # medians of parts


def test_vector_step_script_times_a_batched_world_of_a_checkout(capsys) -> None:
    import json
    from pathlib import Path

    from benchmarks import vector_step

    vector_step.main([str(Path(vector_step.__file__).resolve().parents[1]), "dynamic", "3", "2"])
    out = json.loads(capsys.readouterr().out)
    assert (out["model"], out["copies"], out["pairs"]) == ("dynamic", 3, 2)
    assert out["ms"] > 0 and out["agent_steps_per_s"] > 0


def test_the_crowd_is_near_the_densest_room_the_env_accepts() -> None:
    """The crowd rows' room: the env accepts it, and refuses cells of 2 s_g (2.5 % narrower,
    the limit) and the default home jitter at its radii; it holds the same N in less than half
    the default room's area; the row gives every figure and the target reads its ratio; and
    ``--crowd-pairs none`` asks for no crowd rows."""
    import dataclasses

    import pytest

    import aeroground_env
    from aeroground_env.config import EnvConfig

    cfg = BenchConfig(pairs=(2,), models=("kinematic",), steps=3, warmup=2, crowd_pairs=(4,))
    kwargs = crowd_kwargs(4, "kinematic", cfg)
    crowd = aeroground_env.parallel_env(**kwargs).unwrapped.config
    for denser in ({"cell_size": 2 * crowd.s_g},
                   {"home_jitter": EnvConfig.home_jitter}):
        with pytest.raises(ValueError, match="cell_size"):
            dataclasses.replace(crowd, **denser)
    row = _measure_crowd((4, "kinematic", cfg))
    assert row["density"] == pytest.approx((EnvConfig.cell_size / crowd.cell_size) ** 2)
    assert row["density"] > 2
    for key in ("shielded_ms", "shielded_ms_crowd", "rows_mean_uav", "rows_mean_uav_crowd"):
        assert row[key] > 0, key
    assert row["cost_ratio"] == pytest.approx(row["whole_us_per_agent_crowd"]
                                              / row["whole_us_per_agent"])
    assert row["step_ratio"] == pytest.approx(row["shielded_ms_crowd"] / row["shielded_ms"])
    row = {**row, "pairs": 1000, "cost_ratio": 1.7, "step_ratio": 1.2}
    line = _target_lines(derived([], [], "fast", [row]), crowd=[row])
    assert line["shield per agent, crowd (2.14x dense) / default, N = 1000 (kinematic)"].endswith(
        "1.70  (target <= 1.5: NOT met)")
    assert line["shielded step per agent, crowd / default, N = 1000 (kinematic)"
                ].endswith("1.20  (target <= 1.5: met)")
    import train.cli

    args = train.cli.build_parser().parse_args(["bench", "--crowd-pairs", "none"])
    assert args.crowd_pairs == ()


def test_vector_infos_script_times_every_setting(capsys) -> None:
    import json

    from benchmarks import vector_infos

    vector_infos.main(["2", "1"])
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert {(r["model"], r["setting"]) for r in rows} == {
        (m, s) for m in ("kinematic", "dynamic") for s, _ in vector_infos.settings()}
    assert all(r["ms"] > 0 and r["agent_steps_per_s"] > 0 for r in rows)


@pytest.mark.parametrize("copies", [None, 2], ids=["pettingzoo", "batched"])
def test_shield_parts_script_times_the_shields_parts_within_its_step(capsys, copies) -> None:
    import importlib
    import json

    from benchmarks import shield_parts

    def originals() -> list:  # what each part's owner holds under its name
        out = []
        for _, module, path in shield_parts.PARTS:
            owner = importlib.import_module(module)
            if "." in path:
                owner = getattr(owner, path.split(".")[0])
            name = path.rsplit(".", 1)[-1]
            out.append(owner.__dict__[name] if isinstance(owner, type) else getattr(owner, name))
        return out

    before = originals()
    shield_parts.main(["3", "dynamic", *([] if copies is None else [str(copies)])])
    assert all(a is b for a, b in zip(originals(), before, strict=True))  # every part put back
    out = json.loads(capsys.readouterr().out)
    assert out["pairs"] == 3 and out["copies"] == copies
    ms = out["ms"]
    top = ("ShieldStep.filter_actions", "ShieldStep.select", "ShieldStep.report")
    assert all(ms[k] > 0 for k in ("step", "World.advance", "World.sense", *top,
                                   "quadrotor_pair_rows", "Watcher.select_data"))
    assert "first_order_pair_rows" not in ms  # the quadrotor's rows only
    assert out["shield_ms"] == pytest.approx(sum(ms.get(k, 0.0) for k in (
        *top, "ShieldStep.extend_infos")), abs=1e-3)
    # a part within a part, every step: so are their medians (no copy ends in these 50 steps,
    # where the batched face selects the ended copies' last states outside ShieldStep.select)
    assert ms["Watcher.select_data"] <= ms["ShieldStep.select"]
    assert ms["ShieldStep.filter_actions"] <= ms["step"]


@pytest.mark.skipif(importlib.util.find_spec("numba") is None, reason="numba not installed")
def test_shield_parts_rows_ab_times_both_rows_on_one_episode(capsys, monkeypatch) -> None:
    """``--rows-ab``: the steps take NumPy's pair rows or the compiled ones, 50 each."""
    import json

    from aeroground_env import compiled, kernels
    from benchmarks import shield_parts

    monkeypatch.setattr(kernels, "MIN_ROWS", 0)  # every world takes the env's kernels
    monkeypatch.setattr(kernels, "_decided", [compiled])
    monkeypatch.setattr(kernels, "_companions", {})
    shield_parts.main(["3", "kinematic", "--rows-ab"])
    out = json.loads(capsys.readouterr().out)
    numpy_ms, compiled_ms = out["numpy"]["ms"], out["compiled"]["ms"]
    assert numpy_ms["first_order_pair_rows"] > 0 and "first_order_pair_rows" not in compiled_ms
    assert numpy_ms["Watcher.uav_rows"] > 0 and compiled_ms["Watcher.uav_rows"] > 0
    assert out["shield_ratio"] == pytest.approx(
        out["numpy"]["shield_ms"] / out["compiled"]["shield_ms"], abs=2e-3)


@pytest.mark.skipif(importlib.util.find_spec("numba") is None, reason="numba not installed")
def test_nearest_list_script_times_the_kernels_beside_numpys_reference(capsys,
                                                                       monkeypatch) -> None:
    """Both sides step, each builds its trees, and every function it replaced is put back."""
    import json

    from aeroground_env import compiled, kernels, pairs, state
    from benchmarks import nearest_list

    monkeypatch.setattr(kernels, "MIN_ROWS", 0)
    monkeypatch.setattr(kernels, "_decided", [compiled])
    monkeypatch.setattr(nearest_list, "TABLE", ((300,), (16, 40)))
    before = (compiled.nearest_step, compiled.nearest_by_distance, pairs.NearestList.query,
              state.cKDTree, pairs.COMPILED_BRUTE_FORCE_MAX)
    nearest_list.main(["4", "6"])
    assert before == (compiled.nearest_step, compiled.nearest_by_distance,
                      pairs.NearestList.query, state.cKDTree, pairs.COMPILED_BRUTE_FORCE_MAX)
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [line["model"] for line in lines[:2]] == ["kinematic", "dynamic"]
    for line in lines[:2]:
        for side in ("numpy", "compiled"):
            assert line[side]["query_ms_median"] > 0 and line[side]["trees"] >= 0
    assert [(r["points"], r["rows"]) for r in lines[2:]] == [(300, 16), (300, 40)]
    assert all(r["kernel_us"] > 0 and r["tree_build_and_query_us"] > 0 for r in lines[2:])


def test_staggered_resets_script_times_the_reset_copies_infos(capsys) -> None:
    import json
    from pathlib import Path

    from aeroground_env.batched import BatchedVecEnv
    from benchmarks import staggered_resets

    method = BatchedVecEnv.__dict__["_set_reset_infos"]
    staggered_resets.main([str(Path(staggered_resets.__file__).resolve().parents[1]), "2", "4"])
    assert BatchedVecEnv.__dict__["_set_reset_infos"] is method
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [(r["model"], r["B"], r["steps"]) for r in rows] == [("kinematic", 2, 4),
                                                                ("dynamic", 2, 4)]
    assert all(r["mean_ms"] > 0 and r["reset_infos_ms_per_step"] >= 0 for r in rows)


def test_decline_ab_script_times_a_kernel_beside_the_path_it_replaces(capsys) -> None:
    """Both sides step, the part is timed on each, and the kernel and the part are put back."""
    import json

    from benchmarks import decline_ab
    from shields import compiled
    from shields.watcher import Watcher

    kernel, part = compiled.shared_escape_speeds, Watcher.__dict__["select_data"]
    decline_ab.main(["shields.compiled:shared_escape_speeds",
                     "shields.watcher:Watcher.select_data", "--pairs", "3", "--steps", "3",
                     "--room", "crowd"])
    assert compiled.shared_escape_speeds is kernel and Watcher.__dict__["select_data"] is part
    out = json.loads(capsys.readouterr().out)
    assert out["room"] == "crowd" and out["shielded"]
    for side in ("declined", "kernel"):
        assert out["ms"][side]["step"] > 0 and out["ms"][side]["part"] > 0
