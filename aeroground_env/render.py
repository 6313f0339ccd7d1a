"""Drawing the scene with matplotlib (top view and side view); kept apart from the physics."""

from __future__ import annotations

import math

import matplotlib
import matplotlib.patches
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import EllipseCollection, LineCollection
from matplotlib.figure import Figure

from aeroground_env.config import EnvConfig
from aeroground_env.state import WorldState
from aeroground_env.tasks import Tasks, uav_setpoint, ugv_setpoint

Array = np.ndarray

UAV_COLOUR = "#1f77b4"
UGV_COLOUR = "#ff7f0e"
HIGHLIGHT = "#d62728"


class SceneRenderer:
    """Renders :class:`WorldState` frames: room walls, task loops, UGV bodies with headings and
    landing funnels (ridge circle at 1/sqrt(alpha)), UAVs (hollow once docked), and a red ring on
    highlighted agents. ``interactive`` shows the figure in a window (render_mode "human")."""

    def __init__(self, config: EnvConfig, interactive: bool = False, width_px: int = 960) -> None:
        self.config = config
        self.interactive = interactive and matplotlib.get_backend().lower() != "agg"
        lx, ly = config.room_extent
        side_h = config.room_height
        aspect = (lx + lx) / max(ly, side_h)
        dpi = 80
        width = width_px / dpi
        height = max(3.0, width / aspect + 0.8)
        if self.interactive:
            import matplotlib.pyplot as plt

            plt.ion()
            self.fig = plt.figure(figsize=(width, height), dpi=dpi)
        else:
            self.fig = Figure(figsize=(width, height), dpi=dpi)
            FigureCanvasAgg(self.fig)
        self.fig.subplots_adjust(left=0.05, right=0.98, bottom=0.1, top=0.9, wspace=0.15)
        self.ax_top = self.fig.add_subplot(1, 2, 1)
        self.ax_side = self.fig.add_subplot(1, 2, 2)

    def draw(
        self,
        state: WorldState,
        tasks: Tasks,
        highlight: Array | None = None,
        title: str | None = None,
    ) -> Array:
        """Draw one frame. highlight (2N,) bool. -> (H, W, 3) uint8."""
        cfg = self.config
        lx, ly = cfg.room_extent
        n = state.n_pairs
        highlight = np.zeros(2 * n, dtype=bool) if highlight is None else np.asarray(highlight)
        top, side = self.ax_top, self.ax_side
        top.clear()
        side.clear()
        for ax, (w, h), labels in ((top, (lx, ly), ("x [m]", "y [m]")),
                                   (side, (lx, cfg.room_height), ("x [m]", "z [m]"))):
            ax.add_patch(matplotlib.patches.Rectangle((0, 0), w, h, fill=False, lw=2, ec="k"))
            ax.set_xlim(-0.2, w + 0.2)
            ax.set_ylim(-0.2, h + 0.2)
            ax.set_aspect("equal")
            ax.set_xlabel(labels[0])
            ax.set_ylabel(labels[1])
        top.set_title("top view")
        side.set_title("side view (x-z)")
        self._draw_loops(tasks, n)
        # UGVs: bodies, headings, funnel ridges
        pose = state.ugv_pose
        xy = pose[:, :2]
        d = 2 * cfg.ugv_radius
        top.add_collection(EllipseCollection(
            np.full(n, d), np.full(n, d), np.zeros(n), units="xy", offsets=xy,
            offset_transform=top.transData, facecolors=UGV_COLOUR, alpha=0.6))
        ridge = 2.0 / math.sqrt(cfg.alpha)
        top.add_collection(EllipseCollection(
            np.full(n, ridge), np.full(n, ridge), np.zeros(n), units="xy", offsets=xy,
            offset_transform=top.transData, facecolors="none", edgecolors=UGV_COLOUR,
            linestyles="dotted", linewidths=0.8))
        tip = xy + 1.6 * cfg.ugv_radius * np.column_stack([np.cos(pose[:, 2]), np.sin(pose[:, 2])])
        top.add_collection(LineCollection(np.stack([xy, tip], axis=1), colors="k", linewidths=1.5))
        # UAVs
        du = 2 * cfg.uav_radius
        top.add_collection(EllipseCollection(
            np.full(n, du), np.full(n, du), np.zeros(n), units="xy", offsets=state.uav_pos[:, :2],
            offset_transform=top.transData,
            facecolors=[("none" if landed else UAV_COLOUR) for landed in state.landed],
            edgecolors=UAV_COLOUR, linewidths=1.2))
        # side view: UGV bodies, funnels, UAVs
        for i in range(min(n, 64)):  # the side view of a huge swarm is unreadable anyway
            side.add_patch(matplotlib.patches.Rectangle(
                (xy[i, 0] - cfg.ugv_radius, 0), d, cfg.platform_height, color=UGV_COLOUR,
                alpha=0.6))
            r = np.linspace(-1.2, 1.2, 61)
            z = (cfg.platform_height + cfg.gamma
                 + cfg.beta * cfg.alpha * r * r * np.exp(-cfg.alpha * r * r))
            side.plot(xy[i, 0] + r, z, color=UGV_COLOUR, lw=0.6, ls="dotted")
        side.scatter(state.uav_pos[:, 0], state.uav_pos[:, 2], s=30, c=UAV_COLOUR,
                     edgecolors=UAV_COLOUR)
        if highlight.any():
            pts = np.concatenate([state.uav_pos[:, :2], xy])[highlight]
            top.scatter(pts[:, 0], pts[:, 1], s=220, facecolors="none", edgecolors=HIGHLIGHT,
                        linewidths=1.5)
            side_pts = np.concatenate(
                [state.uav_pos[:, [0, 2]],
                 np.column_stack([xy[:, 0], np.full(n, cfg.platform_height)])])[highlight]
            side.scatter(side_pts[:, 0], side_pts[:, 1], s=220, facecolors="none",
                         edgecolors=HIGHLIGHT, linewidths=1.5)
        status = "landing" if state.landing_signal else "tasks"
        self.fig.suptitle(title or f"t = {state.t:5.2f} s   {status}   "
                          f"landed {int(state.landed.sum())}/{n}")
        self.fig.canvas.draw()
        if self.interactive:
            import matplotlib.pyplot as plt

            plt.pause(1e-3)
        buf = np.asarray(self.fig.canvas.buffer_rgba())
        return np.ascontiguousarray(buf[..., :3])

    def _draw_loops(self, tasks: Tasks, n: int) -> None:
        if n > 64:
            return
        t = np.linspace(0.0, 2 * np.pi / np.maximum(np.abs(tasks.ugv_rate).min(), 1e-6), 90)
        ugv = np.stack([ugv_setpoint(tasks, ti)[0] for ti in t], axis=1)
        period = tasks.uav_knots[:, -1]
        uav = np.stack([uav_setpoint(tasks, ti)[0] for ti in np.linspace(0, period.max(), 120)],
                       axis=1)
        self.ax_top.add_collection(LineCollection(ugv, colors=UGV_COLOUR, linewidths=0.5,
                                                  alpha=0.35))
        self.ax_top.add_collection(LineCollection(uav[..., :2], colors=UAV_COLOUR,
                                                  linewidths=0.5, alpha=0.35, linestyles="dashed"))

    def close(self) -> None:
        if self.interactive:
            import matplotlib.pyplot as plt

            plt.close(self.fig)
