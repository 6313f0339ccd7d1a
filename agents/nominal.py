"""The paper's nominal position controller (section "Distributed Control Units").

``u' = -K (p - p_des) + p_des'`` for UAVs and, in NID offset space, for UGVs, computed from the
observations only (so that it is interchangeable with a learned policy). After the landing signal
a UAV tracks its own UGV's platform with the UGV's velocity as feed-forward, at a height that
follows the landing funnel of ``eq:lcbf`` from above: it stays over the funnel's ridge while far
away and descends only as it comes over the platform, to ``gamma`` above it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from aeroground_env.config import EnvConfig
from aeroground_env.observations import LAYOUT
from agents.base import Array, MatrixPolicy


@dataclass(frozen=True)
class NominalGains:
    """Gains of the nominal controller (diagonal K matrices), 1/s, and the approach clearance."""

    k_uav: float = 1.2
    """K_a of the task tracking, UAV."""
    k_ugv: float = 1.0
    """K_g of the task tracking, UGV (offset point)."""
    k_land_xy: float = 1.5
    """Horizontal gain towards the platform after the landing signal."""
    k_land_z: float = 1.2
    """Vertical gain towards the funnel-following height."""
    clearance: float = 0.25
    """Height kept above the funnel surface while approaching, m (vanishes over the platform)."""
    clearance_radius: float = 0.3
    """Horizontal distance over which the clearance shrinks to 0 at the platform centre, m."""

    def __post_init__(self) -> None:
        for f in fields(self):
            value, may_be_zero = getattr(self, f.name), f.name == "clearance"
            number = not isinstance(value, bool) and isinstance(value, int | float)
            if not (number and math.isfinite(value) and (value >= 0 if may_be_zero
                                                         else value > 0)):
                raise ValueError(f"NominalGains.{f.name} must be a finite number "
                                 f"{'>= 0' if may_be_zero else '> 0'}, got {value!r}")

    @classmethod
    def parse(cls, text: str) -> NominalGains:
        """Gains from ``"name=value:name=value"`` (the others at their defaults; ``""``: all
        defaults), e.g. ``"clearance=0.4:clearance_radius=0.8"``. Raises ValueError naming an
        unknown field or a bad value."""
        names = {f.name for f in fields(cls)}
        values: dict[str, float] = {}
        for item in filter(None, text.split(":")):
            name, sep, number = item.partition("=")
            if not sep or name not in names:
                raise ValueError(f"nominal gains {text!r}: expected name=value items joined by "
                                 f"':', name one of {sorted(names)}; got {item!r}")
            if name in values:
                raise ValueError(f"nominal gains {text!r}: {name} given twice")
            try:
                values[name] = float(number)
            except ValueError:
                raise ValueError(f"nominal gains {text!r}: {name} must be a number, "
                                 f"got {number!r}") from None
        return cls(**values)

    def spec(self) -> str:
        """The ``name=value:...`` text of the gains that differ from the defaults (the inverse
        of :meth:`parse`; ``""`` for the defaults)."""
        default = NominalGains()
        return ":".join(f"{f.name}={getattr(self, f.name)!r}" for f in fields(self)
                        if getattr(self, f.name) != getattr(default, f.name))


class NominalPolicy(MatrixPolicy):
    """Vectorized nominal controller for every agent of an AeroGround env.

    Parameters
    ----------
    env : an AeroGround env or any wrapper of one (only ``env.unwrapped.config`` is read).
    gains : controller gains.
    """

    def __init__(self, env: object, gains: NominalGains | None = None) -> None:
        config = env.unwrapped.config  # type: ignore[attr-defined]
        if not isinstance(config, EnvConfig):
            raise TypeError("NominalPolicy needs an AeroGround env (env.unwrapped.config)")
        self.config = config
        self.gains = gains or NominalGains()

    def act_matrix(self, obs: Array) -> Array:
        """Normalized actions (n, 3) for stacked observations (n, D); UGV rows use 2 columns."""
        cfg, g = self.config, self.gains
        is_uav = obs[:, LAYOUT.is_uav] > 0.5
        landing = obs[:, LAYOUT.landing_signal] > 0.5
        sp_rel, sp_vel = obs[:, LAYOUT.setpoint_rel], obs[:, LAYOUT.setpoint_vel]
        gain = np.where(is_uav, g.k_uav, g.k_ugv)[:, None]
        u = gain * sp_rel + sp_vel
        land = is_uav & landing
        if land.any():
            u[land] = self._landing_velocity(obs[land])
        scale = np.where(is_uav, cfg.v_max, cfg.v_ugv_max)[:, None]
        u[~is_uav, 2] = 0.0
        return np.clip(u / scale, -1.0, 1.0)

    def _landing_velocity(self, obs: Array) -> Array:
        """Track the own platform and descend along the funnel. obs (m, D) -> velocity (m, 3)."""
        cfg, g = self.config, self.gains
        to_platform = obs[:, LAYOUT.partner_rel_pos]  # platform-top centre - UAV centre
        platform_vel = obs[:, LAYOUT.partner_vel]
        d = np.hypot(to_platform[:, 0], to_platform[:, 1])
        height = -to_platform[:, 2]
        target = cfg.gamma + funnel_envelope(d, cfg.alpha, cfg.beta) + g.clearance * np.minimum(
            1.0, d / g.clearance_radius)
        u = np.empty_like(to_platform)
        u[:, :2] = g.k_land_xy * to_platform[:, :2] + platform_vel[:, :2]
        u[:, 2] = g.k_land_z * (target - height)
        return u


def funnel_envelope(d: Array, alpha: float, beta: float) -> Array:
    """Non-decreasing envelope of the funnel height beta alpha l exp(-alpha l), l = d^2: the
    funnel itself inside the ridge (d < 1/sqrt(alpha)), the ridge height beta/e outside."""
    l = np.minimum(d * d, 1.0 / alpha)
    return beta * alpha * l * np.exp(-alpha * l)
