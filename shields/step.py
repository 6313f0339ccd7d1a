"""The shielded step of a world of B copies: filter, (the face steps the world), report.

:class:`ShieldStep` is the one place where the shield's step happens, for both of its faces:
:class:`shields.wrapper.CBFShield` (one copy, PettingZoo) and :class:`shields.vec.ShieldedVecEnv`
(B copies, SB3). Each face stacks its policy's actions, calls :meth:`ShieldStep.filter_actions`,
steps its world with the commands, calls :meth:`ShieldStep.select` on the new state and
:meth:`ShieldStep.report`, then :meth:`ShieldStep.extend_infos` and :meth:`ShieldStep.penalty`
on its infos and rewards. The math is :class:`shields.filter.ShieldFilter`'s, the rows the
:class:`shields.watcher.Watcher`'s (rows never join two copies), and on a non-ideal link
(one copy) each agent builds its rows from the freshest data it has received.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from aeroground_env.config import EnvConfig
from aeroground_env.rewards import intervention_penalty
from aeroground_env.state import WorldState
from shields.config import ShieldConfig
from shields.constraints import ConstraintSet
from shields.edge.transport import EdgeClient
from shields.filter import ShieldFilter
from shields.infos import extend_infos
from shields.link import Link
from shields.telemetry import (
    AgentValues,
    FilterResult,
    ShieldReport,
    agent_values,
)
from shields.watcher import Watcher

__all__ = ["Filtered", "ShieldStep"]

Array = np.ndarray


@dataclass(frozen=True)
class Filtered:
    """One step's filtering: ``commands`` (2P, 3) the normalized commands to hand the world
    (float32; the policy's own with ``enabled=False``), the filters' ``result`` and the rows
    they ``used``."""

    commands: Array
    result: FilterResult
    used: ConstraintSet


class ShieldStep:
    """The shield of a world of ``n_copies`` copies of ``env_config`` (module docstring).

    Parameters
    ----------
    env_config : the scenario of every copy.
    config : the shield's parameters (a non-ideal link needs ``n_copies == 1``).
    n_copies : B.
    """

    def __init__(self, env_config: EnvConfig, config: ShieldConfig, n_copies: int = 1,
                 edge: EdgeClient | None = None) -> None:
        self.config = config
        self.watcher = Watcher(env_config, config)
        self.filter = ShieldFilter(env_config, config, self.watcher)
        """The per-step filter math (:mod:`shields.filter`), on any world state."""
        self.n_agents = 2 * env_config.n_pairs * n_copies
        if not config.link.ideal and n_copies != 1:
            raise ValueError("a non-ideal link (ShieldConfig.link) needs one world copy")
        if edge is not None and n_copies != 1:
            raise ValueError("the edge transport needs one world copy")
        self.edge = edge
        """The Watcher service's transport (:mod:`shields.edge`): the filters' data comes from
        it instead of the in-process Watcher (which then only measures the outcome)."""
        self.link = None if config.link.ideal or edge is not None else Link(config.link,
                                                                            self.n_agents)
        self.state: WorldState | None = None
        self.selection: ConstraintSet | None = None
        """The Watcher's rows at :attr:`state` (the next step's)."""
        self._values: tuple[ConstraintSet, AgentValues] | None = None
        """The set :meth:`values` last measured, and its values."""

    def select(self, state: WorldState, send: bool = True) -> ConstraintSet:
        """The Watcher's rows at ``state``, kept for the next step; ``send`` puts them on the
        link when a message is due (False: at a reset, where :meth:`restart_link` follows)."""
        self.state, self.selection = state, self.watcher.select(state)
        if send and self.edge is not None:  # the localization system reports the poses
            self.edge.publish(state)
        elif send and self.link is not None and self.link.due(self.selection.step):
            self.link.send(self.selection.data, self.selection.step)
        return self.selection

    def restart_link(self, seed: int | None) -> None:
        """A new episode: the link starts from the current selection's data (seeded); the edge
        transport from the Watcher service's first data of the episode."""
        if self.edge is not None:
            assert self.state is not None
            self.edge.reset(self.state)
        elif self.link is not None:
            assert self.selection is not None
            self.link.reset(self.selection.data, seed)

    def rows_in_use(self, deliver: bool = True) -> tuple[ConstraintSet, Array]:
        """The rows each agent's filter has now and the age (2P,) of the data behind them;
        ``deliver`` first hands over the messages due (False: look without changing the
        link)."""
        assert self.selection is not None and self.state is not None
        state = self.state
        if self.edge is not None:
            held = self.edge.deliver(state.step) if deliver else self.edge.held
            assert held is not None
            age = state.step - held.stamp
            if self.config.link.ideal:  # rows that trust fresh data only: late data (a
                # timeout, the Watcher down) means the safe behaviour, at once
                age = np.where(age > 0, self.config.link.watchdog_age + 1, 0)
        elif self.link is None:
            return self.selection, np.zeros(self.n_agents, dtype=int)
        else:
            held = self.link.deliver(state.step)[0] if deliver else self.link.held
            age = state.step - held.stamp  # type: ignore[attr-defined]
        rows = self.watcher.rows(state, held, age,  # type: ignore[arg-type]
                                 self.config.link.age_margin)
        return rows, age

    def filter_actions(self, uav: Array, ugv: Array) -> Filtered:
        """Filter the policy's clipped normalized actions uav (P, 3), ugv (P, 2) at the current
        state with the rows in use."""
        assert self.state is not None
        rows, age = self.rows_in_use()
        u_nominal = self.filter.nominal(uav, ugv)
        result, used = self.filter.filter(self.state, u_nominal, rows, age)
        applied = result.u_safe if self.config.enabled else result.u_nominal
        return Filtered(self.filter.normalized(applied), result, used)

    def values(self, rows: ConstraintSet) -> AgentValues:
        """The barrier values (2P,) of ``rows`` (:func:`shields.telemetry.agent_values`); the
        same object again for the same set (a batched world's step and the report of the
        copies it reset measure one selection: the values are not computed twice)."""
        if self._values is not None and self._values[0] is rows:
            return self._values[1]
        values = agent_values(rows, self.n_agents)
        self._values = (rows, values)
        return values

    def report(self, result: FilterResult, used: ConstraintSet, policy_clipped: Array | None,
               values_after: AgentValues | None = None) -> ShieldReport:
        """The step's report, after :meth:`select` on the new state: ``values_after`` the
        barrier values after the step when they are not the current selection's (a batched
        world's copies that ended and were reset)."""
        assert self.selection is not None
        after = self.values(self.selection) if values_after is None else values_after
        return ShieldReport(result, used, self.selection, after, policy_clipped)

    def idle_report(self) -> ShieldReport:
        """The report of a reset: nothing filtered yet, the rows those of the current
        selection."""
        assert self.selection is not None
        return self.report(FilterResult.idle(self.n_agents), self.selection, None)

    def extend_infos(self, infos: Sequence[dict[str, Any]], agents: Sequence[int] | Array,
                     report: ShieldReport) -> None:
        """Add the shield's keys to the env's info dicts of ``agents`` at the configured level
        (:func:`shields.infos.extend_infos`)."""
        extend_infos(infos, agents, report, self.config.infos)

    def penalty(self, result: FilterResult) -> Array | None:
        """(2P,) the intervention penalty to subtract from the rewards (None when 0)."""
        if self.config.intervention_penalty <= 0:
            return None
        return intervention_penalty(self.config.intervention_penalty, result.intervention)
