"""The observation layout: one named object, its docstring table, and its readers."""

from __future__ import annotations

import ast
import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest

import aeroground_env
from aeroground_env import observations
from aeroground_env.observations import LAYOUT

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("aeroground_env", "agents", "shields", "train", "benchmarks")


def table_rows() -> list[tuple[str, str]]:
    """(index, name) of every row of the table in the module docstring."""
    rows = []
    for line in (observations.__doc__ or "").splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if line.startswith("|") and len(cells) == 3 and cells[0] not in ("index", "") \
                and not set(cells[0]) <= set("-"):
            rows.append((cells[0], cells[1]))
    return rows


def test_the_docstring_table_agrees_with_the_layout_object() -> None:
    rows = table_rows()
    assert [name for _, name in rows] == list(LAYOUT.spans())
    base, size = LAYOUT.base_dim, LAYOUT.neighbour.size
    for index, name in rows:
        start, stop = LAYOUT.spans()[name]
        if name.startswith("neighbour."):
            m = re.fullmatch(r"(\d+) \+ (\d+)k(?: : \+(\d+))?", index)
            assert m is not None, index
            assert (int(m[1]), int(m[2])) == (base + start, size), name
            assert int(m[3] or 1) == stop - start, name
        else:
            first, _, last = index.partition(":")
            assert (int(first), int(last or int(first) + 1)) == (start, stop), name


def test_fields_tile_the_vector_and_the_sizes_are_the_old_constants() -> None:
    assert LAYOUT.base_dim == observations.BASE_DIM == 31
    assert LAYOUT.neighbour.size == observations.NEIGHBOUR_DIM == 8
    assert LAYOUT.dim(4) == observations.observation_dim(4) == 63
    assert LAYOUT.n_neighbors(63) == 4
    with pytest.raises(ValueError, match="62"):
        LAYOUT.n_neighbors(62)
    with pytest.raises(ValueError, match="docked"):
        dataclasses.replace(LAYOUT, docked=25)  # overlaps box_dist


def test_difference_names_the_first_moved_or_missing_field() -> None:
    saved = LAYOUT.as_dict()
    assert LAYOUT.difference(saved) is None
    assert LAYOUT.difference({**saved, "version": "other"}) is None  # a label only
    moved = {**saved, "fields": {**saved["fields"], "setpoint_rel": [13, 16],
                                 "setpoint_vel": [10, 13]}}
    assert "'setpoint_rel'" in LAYOUT.difference(moved)
    missing = {**saved, "fields": {k: v for k, v in saved["fields"].items() if k != "progress"}}
    assert "'progress'" in LAYOUT.difference(missing)
    extra = {**saved, "fields": {**saved["fields"], "wind": [31, 34]}}
    assert "'wind'" in LAYOUT.difference(extra)
    LAYOUT.check(None, "old.zip")  # nothing saved: the current layout
    with pytest.raises(ValueError, match=r"old\.zip.*'setpoint_rel'"):
        LAYOUT.check(moved, "old.zip")


def test_the_writer_puts_each_quantity_under_its_name() -> None:
    env = aeroground_env.parallel_env(n_pairs=3, uav_model="kinematic", n_neighbors=2)
    obs, _ = env.reset(seed=1, options={"landing_signal": True})
    ws = env.world_state()
    matrix = np.stack([obs[a] for a in env.possible_agents])
    np.testing.assert_array_equal(matrix[:, LAYOUT.is_uav], [1, 1, 1, 0, 0, 0])
    assert np.all(matrix[:, LAYOUT.landing_signal] == 1)
    np.testing.assert_allclose(matrix[:3, LAYOUT.control_pos], ws.uav_pos, atol=1e-6)
    blocks = LAYOUT.neighbours(matrix)
    assert blocks.shape == (6, 2, 8) and np.all(blocks[:, :, LAYOUT.neighbour.present] == 1)
    assert matrix[:, LAYOUT.progress].tolist() == [0.0] * 6


def _numeric_observation_subscripts(path: Path) -> list[str]:
    """``obs...[...]`` subscripts with a numeric literal in them (a hand-written slot index)."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if not isinstance(node, ast.Subscript):
            continue
        target = node.value
        while isinstance(target, ast.Subscript):
            target = target.value
        if not (isinstance(target, ast.Name) and target.id.startswith("obs")):
            continue
        numbers = [n for n in ast.walk(node.slice) if isinstance(n, ast.Constant)
                   and isinstance(n.value, int) and not isinstance(n.value, bool)]
        if numbers:
            found.append(f"{path}:{node.lineno}: {ast.unparse(node)}")
    return found


def test_no_numeric_observation_slice_outside_the_layout_module() -> None:
    own = ROOT / "aeroground_env" / "observations.py"
    found = [hit for package in PACKAGES for path in sorted((ROOT / package).rglob("*.py"))
             if path != own for hit in _numeric_observation_subscripts(path)]
    assert found == []
    text = "\n".join(p.read_text() for package in PACKAGES for p in (ROOT / package).rglob("*.py")
                     if p != own)
    assert not re.search(r"\b(BASE_DIM|NEIGHBOUR_DIM)\b", text)


def test_the_scan_catches_a_numeric_slice(tmp_path) -> None:
    sample = tmp_path / "reader.py"
    sample.write_text("def f(obs, obs_d, m):\n"
                      "    return obs[:, 10:13], obs_d['uav_0'][1], obs[m], obs_d['uav_0']\n")
    hits = _numeric_observation_subscripts(sample)
    assert [h.split(": ", 1)[1] for h in hits] == ["obs[:, 10:13]", "obs_d['uav_0'][1]"]
