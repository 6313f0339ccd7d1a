"""The documented safe behaviour when an agent's filter has no usable constraint data.

Used when a QP's data is non-finite or its solver fails (status "fallback") and, with a lossy
link, when an agent's freshest Watcher message is too old (the watchdog).

* UGV: stop (zero offset-point velocity). A stopped UGV is the easiest obstacle for everyone
  else: every other filter already sees its (zero) velocity.
* UAV: stop horizontally and climb to (or hold) the *safe altitude*, above the landing funnel's
  ridge and above every UGV's AGO sphere. Hovering in place is not safe: a UGV can drive under a
  hovering UAV, and its AGO barrier depends on the UGV's motion; above the safe altitude no UGV
  can come within its AGO radius, whatever it does. The climb only uses the agent's own state
  (onboard odometry), never the Watcher's data.
"""

from __future__ import annotations

import numpy as np

from aeroground_env.config import EnvConfig

Array = np.ndarray


def safe_altitude(config: EnvConfig, margin: float) -> float:
    """Lowest altitude at which no UGV can reach a UAV: platform + AGO radius + margin, and at
    least the funnel ridge (platform + gamma + beta/e)."""
    ridge = config.platform_height + config.gamma + config.beta / np.e
    ago = config.platform_height + config.s_ag + margin
    return float(min(max(ridge, ago) + 0.1, config.uav_box[4] - margin))


def fallback_velocity(uav_pos: Array, config: EnvConfig, margin: float) -> Array:
    """Safe UAV velocities (N, 3) from own positions (N, 3): climb to the safe altitude at up to
    v_max, no horizontal motion. UGVs simply get zeros (see module docstring)."""
    z_safe = safe_altitude(config, margin)
    u = np.zeros_like(uav_pos)
    u[:, 2] = np.clip(2.0 * (z_safe - uav_pos[:, 2]), 0.0, config.v_max)
    return u
