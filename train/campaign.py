"""Campaigns that lose nothing: the file of finished episodes, and the engines that run them.

A long evaluation command (``aeroground stress``, ``compare``, ``run --episodes``) is a list of
episodes, each named by a *key* (its cell and seed) that also seeds it, so that its result does
not depend on where, or after which other episodes, it ran. Each finished episode becomes one
row of an :class:`EpisodeLog`, a CSV file appended to and flushed as the episode completes; the
command's tables are computed from those rows, so a resumed campaign's tables equal an
uninterrupted one's. ``resume=True`` reads the rows already there; the command then runs only
the missing keys.

A row is typed by a :class:`Schema`: key columns, *fixed* columns (the settings every episode of
the file shares: a resumed run with other settings is refused) and value columns. Types are
``str``, ``int``, ``float`` (written with ``repr``: read back bit for bit), ``bool``
(``True``/``False``) and ``json`` (lists and dicts). A file that cannot be resumed from (another
header, a half-written last line, a value that does not parse, a repeated key, other settings) is
a :class:`CampaignFileError` naming the file, the line and the fault.

:func:`run_tasks` runs a function over tasks and yields each result as it completes: in this
process (``jobs=1``), in a process pool (``engine="process"``) or on a Ray cluster
(``engine="ray"``: a local one, or the one ``RAY_ADDRESS`` names).
"""

from __future__ import annotations

import csv
import io
import json
import multiprocessing
import os
import signal
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

ENGINES: tuple[str, ...] = ("process", "ray")
"""Where a campaign's episodes run: a local process pool, or a Ray cluster."""
TYPES: tuple[str, ...] = ("str", "int", "float", "bool", "json")

Key = tuple[Any, ...]
Row = dict[str, Any]
T = TypeVar("T")
R = TypeVar("R")


class CampaignFileError(ValueError):
    """A campaign file that cannot be resumed from; the message names the file, the line and
    what is wrong."""


# -------------------------------------------------------------------------------------------------
# the rows file
# -------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Schema:
    """The columns of an episode file, ``(name, type)`` each: ``key`` names an episode,
    ``fixed`` holds the settings every row of a file shares, ``values`` what it measured."""

    key: tuple[tuple[str, str], ...]
    fixed: tuple[tuple[str, str], ...]
    values: tuple[tuple[str, str], ...]

    def __post_init__(self) -> None:
        bad = [(n, t) for n, t in self.columns if t not in TYPES]
        if bad:
            raise ValueError(f"column types must be in {TYPES}, got {bad}")

    @property
    def columns(self) -> tuple[tuple[str, str], ...]:
        return (*self.key, *self.fixed, *self.values)

    @property
    def names(self) -> list[str]:
        return [name for name, _ in self.columns]

    def key_of(self, row: Mapping[str, Any]) -> Key:
        return tuple(row[name] for name, _ in self.key)


def _encode(kind: str, value: Any) -> str:
    if kind == "json":
        return json.dumps(value)
    if kind == "float":
        return repr(float(value))
    if kind == "int":
        return str(int(value))
    return str(value)


def _decode(kind: str, text: str) -> Any:
    if kind == "json":
        return json.loads(text)
    if kind == "bool":
        if text not in ("True", "False"):
            raise ValueError(f"expected True or False, got {text!r}")
        return text == "True"
    return {"str": str, "int": int, "float": float}[kind](text)


class EpisodeLog:
    """The append-only CSV of a campaign's finished episodes (or, with ``path`` None, the same
    in memory only).

    Parameters
    ----------
    path : the CSV file (its folder is created).
    schema : its columns.
    fixed : the value of every fixed column for this run.
    resume : keep the rows already in ``path`` (it must exist and be whole; the fixed columns
        must match); otherwise the file is started anew.
    """

    def __init__(self, path: str | Path | None, schema: Schema, fixed: Mapping[str, Any],
                 resume: bool = False) -> None:
        self.path = None if path is None else Path(path)
        self.schema = schema
        self.fixed = {name: fixed[name] for name, _ in schema.fixed}
        self._rows: dict[Key, Row] = {}
        self._fh: io.TextIOBase | None = None
        if self.path is None:
            return
        if resume:
            if not self.path.is_file():
                raise CampaignFileError(f"nothing to resume: {self.path} does not exist")
            for row in self._read():
                self._rows[schema.key_of(row)] = row
        else:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.path.write_text(self._line(schema.names))
        self._fh = self.path.open("a", newline="")

    # ---- reading -------------------------------------------------------------------------------
    def _read(self) -> Iterator[Row]:
        assert self.path is not None
        path, schema = self.path, self.schema
        text = path.read_text()
        if not text:
            raise CampaignFileError(f"{path} is empty (no header line)")
        if not text.endswith("\n"):
            last = text.count("\n") + 1
            raise CampaignFileError(
                f"{path}: line {last} is incomplete (a half-written row: the run was killed "
                f"while writing it); delete that line, then resume again")
        reader = csv.reader(io.StringIO(text, newline=""))
        header = next(reader)
        if header != schema.names:
            raise CampaignFileError(
                f"{path}: the header is {header}, expected {schema.names} (a file of another "
                f"command or of another version; use another --out or start without --resume)")
        seen: set[Key] = set()
        for fields in reader:
            line = reader.line_num
            if len(fields) != len(schema.names):
                raise CampaignFileError(f"{path}: line {line} has {len(fields)} fields, expected "
                                        f"{len(schema.names)}")
            row: Row = {}
            for (name, kind), value in zip(schema.columns, fields, strict=True):
                try:
                    row[name] = _decode(kind, value)
                except ValueError as err:
                    raise CampaignFileError(f"{path}: line {line}, column {name!r}: {value!r} is "
                                            f"not a valid {kind} ({err})") from None
            key = schema.key_of(row)
            if key in seen:
                raise CampaignFileError(f"{path}: line {line} repeats the episode {key}")
            seen.add(key)
            differ = {k: (row[k], v) for k, v in self.fixed.items() if row[k] != v}
            if differ:
                text = ", ".join(f"{k} {old!r} (this run {new!r})"
                                 for k, (old, new) in differ.items())
                raise CampaignFileError(f"{path}: line {line} was written with other settings: "
                                        f"{text}; resume with the same options, or start another "
                                        f"file")
            yield row

    # ---- writing -------------------------------------------------------------------------------
    @staticmethod
    def _line(fields: Iterable[str]) -> str:
        buffer = io.StringIO()
        csv.writer(buffer, lineterminator="\n").writerow(fields)
        return buffer.getvalue()

    def append(self, values: Mapping[str, Any]) -> Row:
        """Add one finished episode (key and value columns; the fixed ones are added), written
        and flushed to the disk at once. Returns the row as it reads back."""
        row = {**values, **self.fixed}
        encoded = [_encode(kind, row[name]) for name, kind in self.schema.columns]
        parsed = {name: _decode(kind, text) for (name, kind), text
                  in zip(self.schema.columns, encoded, strict=True)}
        if self._fh is not None:
            self._fh.write(self._line(encoded))  # one write: a whole line or (killed) a part
            self._fh.flush()
            os.fsync(self._fh.fileno())
        self._rows[self.schema.key_of(parsed)] = parsed
        return parsed

    def __contains__(self, key: Key) -> bool:
        return key in self._rows

    def __len__(self) -> int:
        return len(self._rows)

    def rows(self, keys: Iterable[Key]) -> list[Row]:
        """The rows of ``keys``, in that order (a key without a row is a KeyError)."""
        return [self._rows[k] for k in keys]

    def missing(self, keys: Iterable[Key]) -> list[Key]:
        """The keys (in their order) that have no row yet."""
        return [k for k in keys if k not in self._rows]

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None

    def __enter__(self) -> EpisodeLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# -------------------------------------------------------------------------------------------------
# engines
# -------------------------------------------------------------------------------------------------
def run_tasks(fn: Callable[[T], R], tasks: Sequence[T], *, engine: str = "process",
              jobs: int = 1) -> Iterator[tuple[T, R]]:
    """Yield ``(task, fn(task))`` for every task as it completes (in any order).

    ``engine="process"``: in this process when ``jobs`` is 1, else in ``jobs`` worker processes
    (which ignore SIGINT: Ctrl-C reaches this process only, which cancels the tasks not started
    and waits for the running ones). ``engine="ray"``: one Ray task per item on a local Ray with
    ``jobs`` CPUs, or on the cluster named by the ``RAY_ADDRESS`` environment variable. ``fn``
    must be a module-level function (workers import it by name).
    """
    if engine not in ENGINES:
        raise ValueError(f"engine must be one of {ENGINES}, got {engine!r}")
    if engine == "ray":
        yield from _on_ray(fn, tasks, jobs)
    elif jobs == 1 or len(tasks) <= 1:
        for task in tasks:
            yield task, fn(task)
    else:
        yield from _in_pool(fn, tasks, jobs)


def _ignore_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _in_pool(fn: Callable[[T], R], tasks: Sequence[T], jobs: int) -> Iterator[tuple[T, R]]:
    # spawned, not forked: a fork of a process that has run torch can deadlock in its threads
    pool = ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("spawn"),
                               initializer=_ignore_sigint)
    try:
        pending: dict[Future[R], T] = {pool.submit(fn, t): t for t in tasks}
        while pending:
            finished, _ = wait(pending, return_when=FIRST_COMPLETED)
            for future in finished:
                yield pending.pop(future), future.result()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def start_ray(num_cpus: int, address: str | None = None) -> bool:
    """Start (or connect to) Ray unless it is running; True when this call started it.

    ``address`` None and no ``RAY_ADDRESS``: a local Ray with ``num_cpus`` logical CPUs, no
    dashboard, no usage report (works offline); otherwise the named cluster.
    """
    import ray

    if ray.is_initialized():
        return False
    settings: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False,
                                "configure_logging": False}
    if address is None and not os.environ.get("RAY_ADDRESS"):
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # offline: no usage report
        settings["num_cpus"] = num_cpus
    try:
        ray.init(address=address, **settings)
    except ConnectionError as err:  # e.g. --address auto with no cluster running
        where = address or os.environ.get("RAY_ADDRESS")
        raise ValueError(f"no Ray cluster at {where!r} ({err}); start one (ray start --head) "
                         f"or drop --address / RAY_ADDRESS to run on a local Ray") from None
    return True


def _on_ray(fn: Callable[[T], R], tasks: Sequence[T], jobs: int) -> Iterator[tuple[T, R]]:
    import importlib.util

    if importlib.util.find_spec("ray") is None:
        raise ValueError("--engine ray needs Ray (no module ray); pip install 'aeroground[rllib]'")
    import ray

    owns = start_ray(jobs)
    try:
        remote = ray.remote(num_cpus=1)(fn)
        pending = {remote.remote(t): t for t in tasks}
        try:
            while pending:
                finished, _ = ray.wait(list(pending), num_returns=1)
                for ref in finished:
                    yield pending.pop(ref), ray.get(ref)
        finally:
            for ref in pending:
                ray.cancel(ref)
    finally:
        if owns:
            ray.shutdown()


def run_missing(fn: Callable[[T], Mapping[str, Any]], tasks: Mapping[Key, T], log: EpisodeLog, *,
                command: str, engine: str = "process", jobs: int = 1,
                unit: str = "episode") -> None:
    """Run ``fn`` on every task whose key has no row in ``log`` yet (:func:`run_tasks`) and
    append each returned row as it completes.

    SIGINT / SIGTERM stop the campaign cleanly at the next finished episode (written like the
    others; the ones still running in other workers are abandoned and rerun on resume), then
    :class:`train.interrupt.TrainingInterrupted` names the file.
    """
    from tqdm import tqdm

    from train.interrupt import Interrupted, StopRequest, TrainingInterrupted

    todo = log.missing(tasks)
    total = len(tasks)
    bar = tqdm(total=total, initial=total - len(todo), unit=unit, disable=None)
    try:
        with StopRequest() as stop:
            for _, row in run_tasks(fn, [tasks[k] for k in todo], engine=engine, jobs=jobs):
                log.append(row)
                bar.update(1)
                if stop:
                    break
    finally:
        bar.close()
    if stop:
        raise TrainingInterrupted(Interrupted(
            command=command, signal_name=stop.signal_name or "signal",
            progress=f"{total - len(log.missing(tasks))}/{total} {unit}s",
            saved=str(log.path or "nothing (no file)"),
            resume="the same command with --resume", exit_status=stop.exit_status()))
