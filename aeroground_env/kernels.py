"""Which implementation the env's hot loops take: NumPy (the reference) or numba's compiled
kernels (:mod:`aeroground_env.compiled`), which give the same values bit for bit.

A world of at least :data:`MIN_ROWS` agent rows (a large env, or a batched world's copies
together) asks :func:`compiled_for`; smaller ones always take NumPy (the kernels would save
microseconds there, and numba's import costs about 0.3 s). What the compiled kernels stand for
is decided once per process, at the first large world:

- ``$AEROGROUND_ENV_KERNELS`` when set (``"numpy"`` or ``"compiled"``);
- the kernels, where numba is installed and they load from numba's on-disk cache (well under a
  second, never a compilation);
- else NumPy, and where numba is installed a background process compiles the kernels into the
  cache (``python -m aeroground_env.compiled``), so that later processes take them and no step
  ever waits for the compiler.

The decision is written into ``$AEROGROUND_ENV_KERNELS``, so that worker processes started
afterwards take the same. Other packages' compiled hot loops (the shield's rows,
:mod:`shields.compiled`) are *companions* of these kernels: a world takes a companion's kernels
where it takes the env's and the companion's load from numba's cache (else NumPy for the rest
of the process, and the companion's own background compilation). A kernel that raises is
answered by NumPy with a ``RuntimeWarning`` (and not tried again in the process): a failure is
never a wrong answer. Inputs a kernel does
not take as they are (shapes NumPy would broadcast, indices it would wrap or refuse, dtypes it
would keep: :class:`aeroground_env.compiled.Decline`) are NumPy's, call by call.
"""

from __future__ import annotations

import importlib
import importlib.util
import os
import subprocess
import sys
import warnings
from collections.abc import Iterable
from pathlib import Path
from types import ModuleType
from typing import Any

__all__ = ["KERNELS_ENV", "MIN_ROWS", "call", "companion_for", "compiled_for", "disable",
           "load_cached", "start_compiling"]

KERNELS_ENV = "AEROGROUND_ENV_KERNELS"
"""Environment variable that fixes the choice ("numpy" or "compiled")."""

MIN_ROWS = 256
"""The fewest agent rows (2 N pairs times the copies, two per pair also where a kernel works on
the UAVs alone) for which the compiled kernels are used."""

_decided: list[ModuleType | None] = []
"""The compiled kernels' module in this process, or None (NumPy), once decided."""
_companions: dict[str, ModuleType | None] = {}
"""Each companion module's decision in this process (module name -> module, or None: NumPy)."""


def compiled_for(rows: int) -> ModuleType | None:
    """The compiled kernels' module for a world of ``rows`` agent rows, or None: NumPy."""
    if rows < MIN_ROWS:
        return None
    if not _decided:
        _decided.append(_decide())
        os.environ[KERNELS_ENV] = "numpy" if _decided[0] is None else "compiled"
    return _decided[0]


def companion_for(module: str, rows: int) -> ModuleType | None:
    """The companion ``module`` (the name of a module of numba kernels with ``Decline``,
    ``load_cached()`` and ``compile_in_background()``, as :mod:`aeroground_env.compiled`) for a
    world of ``rows`` agent rows, or None: NumPy. Decided once per process, at the first world
    that takes the env's kernels: the companion where its kernels load from numba's cache
    (never a compilation in a step, whatever ``$AEROGROUND_ENV_KERNELS`` says), else NumPy and
    a background compilation into the cache for later processes."""
    if compiled_for(rows) is None:
        return None
    if module not in _companions:
        try:
            companion: ModuleType | None = importlib.import_module(module)
        except ImportError:  # numba there for the env's kernels, the companion's broken
            companion = None
        if companion is not None and not companion.load_cached():
            companion.compile_in_background()
            companion = None
        _companions[module] = companion
    return _companions[module]


def call(rows: int, name: str, *args: Any, module: str | None = None, **kwargs: Any) -> Any:
    """The compiled kernel ``name``'s answer (called with ``args`` and ``kwargs``) for a world
    of ``rows`` agent rows, or None where NumPy answers: the kernels were not chosen, or the
    kernel raised (then :func:`disable`). ``module``: a companion's kernel
    (:func:`companion_for`), else the env's."""
    compiled = compiled_for(rows) if module is None else companion_for(module, rows)
    if compiled is None:
        return None
    try:
        return getattr(compiled, name)(*args, **kwargs)
    except compiled.Decline:  # inputs the kernel does not take as they are: NumPy's call
        return None
    except Exception as err:  # a kernel failure must not become a wrong answer
        disable(err)
        return None


def disable(err: BaseException) -> None:
    """After a kernel raised ``err``: NumPy for the rest of the process, with a warning."""
    warnings.warn(f"the env's compiled kernels raised {err!r}; NumPy answers from now on",
                  RuntimeWarning, stacklevel=4)
    _decided[:] = [None]
    os.environ[KERNELS_ENV] = "numpy"  # and in the workers started from here


def _decide() -> ModuleType | None:
    chosen = os.environ.get(KERNELS_ENV) or None  # set but empty: as if unset
    if chosen is not None and chosen not in ("numpy", "compiled"):
        raise ValueError(f"${KERNELS_ENV} must be 'numpy' or 'compiled', got {chosen!r}")
    if chosen == "numpy":
        return None
    if importlib.util.find_spec("numba") is None:
        if chosen == "compiled":
            raise ValueError(f"${KERNELS_ENV}=compiled needs numba: "
                             "pip install 'aeroground[speed]'")
        return None
    try:
        compiled = importlib.import_module("aeroground_env.compiled")
    except ImportError as err:  # numba there but broken
        if chosen == "compiled":
            raise ValueError(f"${KERNELS_ENV}=compiled, but the kernels do not import: "
                             f"{err}") from err
        return None
    if chosen == "compiled" or compiled.load_cached():
        return compiled
    compiled.compile_in_background()
    return None


def load_cached(kernels: Iterable[tuple[Any, tuple]]) -> bool:
    """Make numba ``kernels`` (each a dispatcher and the arguments of its one signature) ready
    from numba's on-disk cache, never compiling: True when every one is (compiled or loaded in
    this process before, or loaded now), False when one would have to be compiled (no cache, a
    stale one, a cache numba cannot read). Shared by these kernels and the QP's
    (:mod:`shields.qp.compiled`)."""
    import numba

    try:
        for kernel, args in kernels:
            sig = tuple(numba.typeof(a) for a in args)
            if sig in kernel.overloads:
                continue
            if kernel._cache.load_overload(sig, kernel.targetctx) is None:
                return False
            kernel.compile(sig)  # found in the cache: loaded, not compiled
            if sig not in kernel.overloads:
                return False
    except Exception:  # numba's cache internals moved: as if there were no cache
        return False
    return True


def start_compiling(module: str, started: list[subprocess.Popen]) -> None:
    """Start, once per ``started`` list, a detached ``python -m module`` that compiles its
    kernels into numba's cache for later processes (its output discarded: a failure only leaves
    the cache empty), from the package's own tree whatever the caller's path."""
    if started:
        return
    started.append(subprocess.Popen(
        [sys.executable, "-m", module], cwd=Path(__file__).resolve().parents[1],
        stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        start_new_session=True))
