"""The resume point of a training run: ``OUT/resume/state.json`` and the files it names.

A training engine (``train.ppo``, ``train.rllib``) saves its complete state at safe points (after
an update: the model with its optimizer, the observation normalization, the RNG state, the
step count and its running statistics) into files under ``OUT``, then calls
:func:`write_state`, which records them in ``state.json`` with a SHA-256 checksum each and
deletes the resume files of the previous point. ``state.json`` is replaced atomically, last, so
a run killed at any moment leaves either the previous resume point or the new one, whole.

:func:`read_state` refuses, with a :class:`ResumeFileError` naming the file and the fault, a
missing, truncated or corrupt ``state.json``, one of another format version or engine, and a
named file that is missing or whose checksum differs (truncated or changed after the save).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, TypeVar

C = TypeVar("C")

FORMAT = "aeroground-train-resume"
"""The ``format`` entry of every ``state.json``."""
VERSION = 1
"""Bumped whenever the state's meaning changes; a state of another version is refused."""
RESUME_DIR = "resume"
"""Folder under the run's output folder that holds ``state.json`` and the engine's files."""
STATE_FILE = "state.json"


class ResumeFileError(ValueError):
    """A resume state that cannot be used; the message names the file and what is wrong."""


@dataclass(frozen=True)
class ResumeState:
    """One resume point of a run.

    engine ``sb3`` or ``rllib``; config the run's config (``as_dict``); done the progress in the
    engine's unit (agent-steps for sb3, iterations for rllib); complete whether the run reached
    its end; files the engine's files, name -> path relative to the output folder; progress the
    engine's running totals (statistics, checkpoints, seconds, ...), JSON.
    """

    engine: str
    config: dict[str, Any]
    done: int
    complete: bool
    files: dict[str, str]
    progress: dict[str, Any] = field(default_factory=dict)
    format: str = FORMAT
    version: int = VERSION


def resume_dir(out: str | Path) -> Path:
    """``OUT/resume`` (created)."""
    path = Path(out) / RESUME_DIR
    path.mkdir(parents=True, exist_ok=True)
    return path


def checksum(path: Path) -> str:
    """SHA-256 of a file, or of a folder's files (relative names and contents, sorted)."""
    digest = hashlib.sha256()
    files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
    for p in files:
        if path.is_dir():
            digest.update(str(p.relative_to(path)).encode())
        with p.open("rb") as fh:
            for block in iter(lambda fh=fh: fh.read(1 << 20), b""):
                digest.update(block)
    return digest.hexdigest()


def write_state(out: str | Path, state: ResumeState) -> Path:
    """Record ``state`` (its files already written) in ``OUT/resume/state.json``, atomically,
    and delete the files under ``OUT/resume`` that it does not name. Returns the state file."""
    out = Path(out)
    folder = resume_dir(out)
    sums = {name: checksum(out / rel) for name, rel in state.files.items()}
    payload = {**asdict(state), "checksums": sums}
    target = folder / STATE_FILE
    partial = target.with_suffix(".json.partial")
    with partial.open("w") as fh:
        fh.write(json.dumps(payload, indent=2) + "\n")
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(partial, target)
    keep = {(out / rel).resolve() for rel in state.files.values()} | {target.resolve()}
    for entry in folder.iterdir():
        if entry.resolve() not in keep:
            shutil.rmtree(entry) if entry.is_dir() else entry.unlink()
    return target


def read_state(out: str | Path, engine: str) -> ResumeState:
    """The resume point saved under ``OUT`` by ``engine``, checked (see the module docstring)."""
    out = Path(out)
    path = out / RESUME_DIR / STATE_FILE
    if not out.is_dir():
        raise ResumeFileError(f"nothing to resume: {out} is not a folder")
    if not path.is_file():
        raise ResumeFileError(f"nothing to resume in {out}: no {RESUME_DIR}/{STATE_FILE} (the run "
                              "was not started by this version, or stopped before its first "
                              "update)")
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ResumeFileError(f"{path} is truncated or corrupt (not valid JSON: {err})") from None
    if not isinstance(data, Mapping) or data.get("format") != FORMAT:
        raise ResumeFileError(f"{path} is not an AeroGround resume state (format "
                              f"{data.get('format') if isinstance(data, Mapping) else None!r})")
    if data.get("version") != VERSION:
        raise ResumeFileError(f"{path} has format version {data.get('version')!r}; this version "
                              f"of aeroground reads version {VERSION} only (start a new run)")
    if data.get("engine") != engine:
        raise ResumeFileError(f"{path} is a resume state of the {data.get('engine')!r} engine, "
                              f"not {engine!r} (use --engine {data.get('engine')})")
    sums = data.pop("checksums", {})
    try:
        state = ResumeState(**data)
    except TypeError as err:
        raise ResumeFileError(f"{path} has unexpected entries: {err}") from None
    for name, rel in state.files.items():
        file = out / rel
        if not file.exists():
            raise ResumeFileError(f"{file} is missing (named by {path} as {name!r})")
        if checksum(file) != sums.get(name):
            raise ResumeFileError(f"{file} is truncated or corrupt: its checksum differs from the "
                                  f"one recorded in {path} when it was saved")
    return state


def read_run(out: str | Path, engine: str, from_dict: Callable[[Mapping[str, Any]], C],
             total: Callable[[C], str], progress_bar: bool | None = None) -> tuple[ResumeState, C]:
    """The resume point of an unfinished run under ``OUT`` (:func:`read_state`) and its config
    (``from_dict`` of the saved one, a dataclass with ``out`` and ``progress_bar``: ``out`` set
    to OUT, ``progress_bar`` to the one given unless None); ``total(config)`` words the run's
    end for the error of a complete run (e.g. ``3000 agent-steps``)."""
    state = read_state(out, engine)
    path = Path(out) / RESUME_DIR / STATE_FILE
    try:
        config = from_dict(state.config)
    except (TypeError, ValueError) as err:
        raise ResumeFileError(f"{path} holds a config this version cannot use: {err}") from None
    if state.complete:
        raise ResumeFileError(f"{path}: the run is complete ({state.done} of {total(config)}); "
                              "nothing to resume")
    changes: dict[str, Any] = {"out": str(out)}
    if progress_bar is not None:
        changes["progress_bar"] = progress_bar
    return state, replace(config, **changes)  # type: ignore[type-var]
