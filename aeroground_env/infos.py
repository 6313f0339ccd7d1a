"""Info dicts built on first read.

Every agent of an env step gets an info dict, and at N = 1000 building 2000 of them (the env's
keys and the shield's table) costs more than the shield's whole filter. Most callers never read
them (a training loop), some read a few keys of a few agents, some read all. So an info is a
:class:`LazyInfo`: a real ``dict`` (``isinstance``, ``dict(info)``, ``==``, pickling and
``copy`` work as for a plain one) whose known keys are filled in on the first read of one of them
or of the whole dict; any other lookup (SB3's ``info.get("episode")``) costs nothing.

What fills it is the step's *source*, an object with ``keys`` (the keys it fills) and
``info(agent) -> dict``:

- :class:`AgentInfos`: each agent's dict built on its own first read (the parallel env's
  step: the env's keys, :func:`aeroground_env.env.env_infos`, extended by layers such as
  the shield's table, :class:`shields.telemetry.ShieldInfos`);
- :class:`StepInfos`: every agent's dict of the step built at once on the first read of any
  (the batched vector env's copies).

A source reads only what it captured at its step (arrays of its own, snapshots), so an info
read several steps later still describes its own step.

What a ``dict`` subclass cannot do: code that reads a dict's storage without calling its
methods sees an unread info as empty. In the standard library that is ``json``'s C encoder
(``json.dumps(info)`` gives ``{}``; with ``indent`` it is right); outside it, C extensions such
as dm-tree's ``flatten`` and orjson. Read the infos first: :func:`plain` (or ``dict(info)``).
Everything that goes through the dict's methods (``in``, ``get``, ``[]``, iteration, ``len``,
``==`` and ``!=``, ``|``, ``dict(info)``, ``{**info}``, ``copy``, ``pickle``) sees the full
info.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any, Protocol

__all__ = ["AgentInfos", "InfoLayer", "LazyInfo", "StepInfos", "lazy_info", "lazy_infos", "plain"]


class InfoSource(Protocol):
    keys: frozenset[str]

    def info(self, agent: int) -> dict[str, Any]: ...


class InfoLayer(Protocol):
    """Adds keys to an agent's info (:meth:`AgentInfos.extend`)."""

    keys: frozenset[str]

    def extend(self, agent: int, info: dict[str, Any]) -> None: ...


class LazyInfo(dict):
    """One agent's info, a ``dict``: its own keys at once; the keys of its source are filled in
    on the first read of one of them or of the whole dict (iteration, ``len``, ``==``,
    ``dict(info)``, ...). Keys the caller set win over the source's. Made by :func:`lazy_info`
    and :func:`lazy_infos`."""

    __slots__ = ("_agent", "_step")
    _step: InfoSource | None
    _agent: int

    def _fill(self) -> None:
        step = getattr(self, "_step", None)  # unset when built by the constructor alone
        if step is not None:
            self._step = None
            for key, value in step.info(self._agent).items():
                if not dict.__contains__(self, key):  # its own and set keys win
                    dict.__setitem__(self, key, value)

    def _lazy(self, key: object) -> bool:
        """Whether ``key`` is still to be filled in."""
        step = getattr(self, "_step", None)
        return step is not None and key in step.keys and not dict.__contains__(self, key)

    def __getitem__(self, key: str) -> Any:
        if self._lazy(key):
            self._fill()
        return dict.__getitem__(self, key)

    def get(self, key: str, default: Any = None) -> Any:
        if self._lazy(key):
            self._fill()
        return dict.get(self, key, default)

    def setdefault(self, key: str, default: Any = None) -> Any:
        if self._lazy(key):
            self._fill()
        return dict.setdefault(self, key, default)

    def pop(self, key: str, *default: Any) -> Any:
        if self._lazy(key):
            self._fill()
        return dict.pop(self, key, *default)

    def __delitem__(self, key: str) -> None:
        if self._lazy(key):
            self._fill()
        dict.__delitem__(self, key)

    def __contains__(self, key: object) -> bool:
        return self._lazy(key) or dict.__contains__(self, key)

    def __iter__(self) -> Iterator[str]:
        self._fill()
        return dict.__iter__(self)

    def __len__(self) -> int:
        self._fill()
        return dict.__len__(self)

    def __eq__(self, other: object) -> bool:
        self._fill()
        if isinstance(other, LazyInfo):
            other._fill()
        return dict.__eq__(self, other)

    def __ne__(self, other: object) -> bool:
        return not self.__eq__(other)

    __hash__ = None  # type: ignore[assignment]

    def __or__(self, other: Any) -> Any:
        return self.copy() | other

    def __ror__(self, other: Any) -> Any:
        return other | self.copy()

    def __reversed__(self) -> Iterator[str]:
        self._fill()
        return dict.__reversed__(self)

    def keys(self) -> Any:
        self._fill()
        return dict.keys(self)

    def values(self) -> Any:
        self._fill()
        return dict.values(self)

    def items(self) -> Any:
        self._fill()
        return dict.items(self)

    def popitem(self) -> tuple[str, Any]:
        self._fill()
        return dict.popitem(self)

    def clear(self) -> None:
        self._step = None
        dict.clear(self)

    def copy(self) -> dict[str, Any]:
        self._fill()
        return dict(dict.items(self))

    def __reduce__(self) -> tuple[Any, ...]:
        """Pickled, copied and deep-copied as the plain dict it stands for."""
        return (dict, (self.copy(),))

    def __repr__(self) -> str:
        self._fill()
        return f"LazyInfo({dict.__repr__(self)})"


def plain(infos: Mapping[Any, dict[str, Any]]) -> dict[Any, dict[str, Any]]:
    """``infos`` (agent -> info) with every info a plain ``dict``, read now: for code that
    reads a dict's storage without its methods (the ``json`` module's C encoder, dm-tree,
    orjson), which would see an unread :class:`LazyInfo` as empty."""
    return {agent: info.copy() if isinstance(info, LazyInfo) else info
            for agent, info in infos.items()}


def lazy_info(step: InfoSource, agent: int, own: dict[str, Any] | None = None) -> LazyInfo:
    """The :class:`LazyInfo` of agent ``agent`` of ``step``, with its own keys ``own``."""
    info = LazyInfo() if own is None else LazyInfo(own)
    info._step, info._agent = step, agent
    return info


def lazy_infos(step: InfoSource, agents: Sequence[int]) -> list[LazyInfo]:
    """The :class:`LazyInfo` of each of ``agents`` of ``step`` (no own keys), made in bulk."""
    infos = [LazyInfo() for _ in agents]
    for info, agent in zip(infos, agents, strict=True):
        info._step, info._agent = step, agent
    return infos


class StepInfos:
    """Source that builds every agent's info of a step at once, on the first read of any:
    ``build()`` returns them indexed by agent; ``keys`` the keys every one of them has."""

    __slots__ = ("_build", "_infos", "keys")

    def __init__(self, build: Callable[[], Sequence[dict[str, Any]]],
                 keys: frozenset[str]) -> None:
        self._build, self._infos, self.keys = build, None, keys

    def info(self, agent: int) -> dict[str, Any]:
        if self._infos is None:
            self._infos = self._build()
        return self._infos[agent]


class AgentInfos:
    """Source that builds each agent's info on its own first read: ``build(agent)`` gives the
    base dict, then every layer (:meth:`extend`) adds its keys, in the order they were added."""

    __slots__ = ("_build", "_layers", "keys")

    def __init__(self, build: Callable[[int], dict[str, Any]], keys: frozenset[str]) -> None:
        self._build, self.keys = build, keys
        self._layers: list[InfoLayer] = []

    def extend(self, layer: InfoLayer) -> None:
        """Add ``layer``'s keys to every agent's info of the step (before any is read: infos
        already read keep what they had)."""
        self._layers.append(layer)
        self.keys = self.keys | layer.keys

    def info(self, agent: int) -> dict[str, Any]:
        out = self._build(agent)
        for layer in self._layers:
            layer.extend(agent, out)
        return out
