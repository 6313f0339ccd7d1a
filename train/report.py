"""Tables, plots and animations of episodes measured by :mod:`train.rollout` (the figures
themselves are :mod:`train.metrics`)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import fields
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from train.metrics import EpisodeMetrics, Summary, json_ready, summarize
from train.rollout import FAMILIES

__all__ = ["EPISODE_FIELDS", "FrameRecorder", "json_ready", "metrics_from_row", "metrics_row",
           "save_plots", "summarize", "summary_table"]

Array = np.ndarray


def _column_type(annotation: str) -> str:
    """The :mod:`train.campaign` column type of an :class:`EpisodeMetrics` field."""
    return annotation if annotation in ("int", "float", "str") else "json"


EPISODE_FIELDS: tuple[tuple[str, str], ...] = tuple(
    (f.name, _column_type(str(f.type))) for f in fields(EpisodeMetrics) if f.name != "trace")
"""``(field, column type)`` of every :class:`EpisodeMetrics` field but the trace: the value
columns of ``aeroground run --log`` (lists and dicts as JSON)."""


def metrics_row(m: EpisodeMetrics) -> dict[str, Any]:
    """One episode as a row of :data:`EPISODE_FIELDS` (:func:`metrics_from_row` inverts it)."""
    return {name: getattr(m, name) for name, _ in EPISODE_FIELDS}


def metrics_from_row(row: dict[str, Any]) -> EpisodeMetrics:
    """The :class:`EpisodeMetrics` of a row (no trace)."""
    return EpisodeMetrics(**{name: row[name] for name, _ in EPISODE_FIELDS})


def _kinds(counts: dict[str, int]) -> str:
    return "  ".join(f"{k} {v}" for k, v in counts.items())


def summary_table(summary: Summary, title: str = "") -> str:
    """The human-readable :class:`Summary` (one metric per line)."""
    s = summary
    seps = "  ".join(
        f"{k} {'-' if not np.isfinite(v) else f'{v:.2f}'} m (radius {s.radius[k]:.2f})"
        for k, v in s.min_separation.items())
    heights = "  ".join(f"{k} {'-' if not np.isfinite(s.min_h[k]) else f'{s.min_h[k]:.3f}'}"
                        for k in ("AGC", "box"))
    times = sorted(s.landing_times)
    at = ("  at t = " + ", ".join(f"{t:.1f}" for t in times) + " s") if 0 < len(times) <= 8 else ""
    rows = [
        ("UAVs landed", f"{s.landed}/{s.uavs}  ({100 * s.landing_rate:.0f}%){at}"),
        ("time to land", "-" if not np.isfinite(s.time_to_land)
         else f"{s.time_to_land:.1f} s after the signal (mean)"),
        ("task tracking error", f"{s.tracking_error:.3f} m (mean)"),
        ("collisions (events)", _kinds(s.collisions_by_kind)),
        ("safety violations h<0", _kinds(s.violations_by_family) + "  (agent-rows)"),
        ("min separation", seps),
        ("min h (m)", heights),
        ("intervention", f"mean {s.intervention_mean:.3f} m/s  max "
                         f"{s.intervention_max:.2f} m/s  on "
                         f"{100 * s.intervened_share:.1f}% of agent-steps"),
        ("active rows per agent", f"mean {s.rows_mean:.1f}  max {s.rows_max}  (full: "
                                  f"UAV 2N+4 = {s.full_rows_uav}, UGV N+3 = "
                                  f"{s.full_rows_ugv})"),
        ("QP statuses", f"optimal {s.statuses['optimal']}  relaxed {s.statuses['relaxed']}  "
                        f"fallback {s.statuses['fallback']}"),
        ("links to the Watcher", f"{s.links_star} (star)  vs  {s.links_full} fully connected"),
        ("time per step", f"shield {s.shield_ms_per_step:.2f} ms  env "
                          f"{s.env_ms_per_step:.2f} ms"),
        ("return per agent", f"{s.return_per_agent:.2f}"),
    ]
    width = max(len(k) for k, _ in rows)
    lines = [title] if title else []
    lines += [f"{k:<{width}}  {v}" for k, v in rows]
    return "\n".join(lines)


def _figure(width: float = 7.0, height: float = 3.2, rows: int = 1, cols: int = 1):
    fig = Figure(figsize=(width, height), dpi=100)
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, cols, squeeze=False)
    return fig, axes


def save_plots(episode: EpisodeMetrics, directory: str | Path) -> list[Path]:
    """PNG plots of one traced episode: barrier minima per family, intervention norm, active
    rows, and the 3-D trajectories of landings. Returns the paths written."""
    trace = episode.trace
    if trace is None or len(trace.t) == 0:
        raise ValueError("the episode has no trace: run it with keep_trace=True")
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    paths = []

    fig, axes = _figure(9.0, 5.0, 2, 3)
    for ax, k, fam in zip(axes.ravel(), range(len(FAMILIES)), FAMILIES, strict=False):
        h = np.where(np.isfinite(trace.h_min[:, k]), trace.h_min[:, k], np.nan)
        ax.plot(trace.t, h, lw=1.2)
        if np.all(np.isnan(h)):
            ax.text(0.5, 0.5, "no row of this kind\nwas ever active", ha="center",
                    va="center", transform=ax.transAxes, fontsize=9)
        ax.axhline(0.0, color="r", lw=0.8, ls="--")
        ax.set_title(f"min h, {fam}" + (" (m^2)" if fam in ("AA", "AGO", "GG") else " (m)"),
                     fontsize=9)
        ax.set_xlabel("t [s]", fontsize=8)
    axes[1, 2].axis("off")
    fig.suptitle("smallest barrier value per family (env radii; < 0 is a violation)")
    fig.tight_layout()
    paths.append(_save(fig, out / "h_min.png"))

    paths.append(_time_plot(
        trace.t, [(trace.intervention_mean, "mean over agents", "-"),
                  (trace.intervention_max, "max over agents", "-")],
        "|u_safe - u_nominal| [m/s]", "shield intervention", out / "intervention.png"))
    paths.append(_time_plot(
        trace.t, [(trace.rows_mean, "mean per agent", "-"), (trace.rows_max, "max per agent", "-"),
                  (np.full(len(trace.t), episode.full_rows_uav), "full UAV rows 2N+4", ":"),
                  (np.full(len(trace.t), episode.full_rows_ugv), "full UGV rows N+3", ":")],
        "constraint rows", "rows the Watcher activates", out / "active_rows.png"))
    paths.append(_landing_plot(episode, out / "landing_3d.png"))
    return paths


def _time_plot(t: Array, series: list[tuple[Array, str, str]], ylabel: str, title: str,
               path: Path) -> Path:
    """One plot of several (values (T,), label, line style) series over t (T,) s."""
    fig, axes = _figure()
    ax = axes[0, 0]
    for values, label, style in series:
        ax.plot(t, values, style, label=label)
    ax.set_xlabel("t [s]")
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=8)
    ax.set_title(title)
    fig.tight_layout()
    return _save(fig, path)


def curve_plot(csv_path: str | Path, path: str | Path, title: str = "",
               others: Mapping[str, str | Path] | None = None, label: str = "") -> Path:
    """The landing-rate curve of a training run: ``landing_rate`` (running, last 100 episodes)
    against agent-steps from its ``curve.csv`` (:class:`train.callbacks.CurveLogger`), with the
    run's wall-clock minutes on a second axis; ``others`` (label -> curve.csv) are drawn beside
    it (dashed) for comparison, the run itself under ``label`` (then without the wall-clock
    axis). -> the PNG written."""
    rows = _curve_rows(csv_path)
    fig, axes = _figure()
    ax = axes[0, 0]
    ax.plot(rows["timesteps"], 100 * rows["landing_rate"], lw=1.5, marker="." if rows.size < 2
            else None, label=label or None)
    for other, other_path in (others or {}).items():
        more = _curve_rows(other_path)
        ax.plot(more["timesteps"], 100 * more["landing_rate"], lw=1.2, ls="--", label=other)
    ax.set_xlabel("agent-steps trained")
    ax.set_ylabel("UAVs landed, last 100 episodes [%]")
    ax.set_ylim(0, 102)
    ax.grid(alpha=0.3)
    if others:
        ax.legend(fontsize=8, loc="center right")
    if not others and rows.size >= 2:  # its wall clock on top (other runs would not share it)
        top = ax.secondary_xaxis("top", functions=(
            lambda x: np.interp(x, rows["timesteps"], rows["wall_s"] / 60.0),
            lambda m: np.interp(m, rows["wall_s"] / 60.0, rows["timesteps"])))
        top.set_xlabel("wall clock [min]")
    ax.set_title(title or "training landing rate", fontsize=10)
    fig.tight_layout()
    return _save(fig, Path(path))


def _curve_rows(csv_path: str | Path) -> Array:
    rows = np.genfromtxt(csv_path, delimiter=",", names=True, dtype=float, ndmin=1)
    if rows.size == 0:
        raise ValueError(f"{csv_path} has no rows yet")
    return rows


def _landing_plot(episode: EpisodeMetrics, path: Path, pairs: int = 3) -> Path:
    trace = episode.trace
    assert trace is not None
    fig = Figure(figsize=(6.5, 5.0), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(projection="3d")
    order = np.argsort([t if np.isfinite(t) else np.inf for t in episode.landing_times])
    signal = np.searchsorted(trace.t, episode.signal_time) if np.isfinite(
        episode.signal_time) else 0
    for rank, i in enumerate(order[:pairs]):
        colour = f"C{rank}"
        uav, ugv = trace.uav_pos[signal:, i], trace.ugv_pose[signal:, i]
        ax.plot(uav[:, 0], uav[:, 1], uav[:, 2], color=colour, lw=1.5, label=f"uav_{i}")
        ax.plot(ugv[:, 0], ugv[:, 1], np.zeros(len(ugv)), color=colour, lw=1.0, ls="--",
                label=f"ugv_{i}")
        landed = np.flatnonzero(trace.landed[signal:, i])
        if len(landed):
            k = landed[0]
            ax.scatter(*uav[k], color=colour, marker="v", s=50)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.set_title("landing on moving UGVs (from the signal; v: touchdown)")
    ax.legend(fontsize=7, ncol=2)
    return _save(fig, path)


def _save(fig: Figure, path: Path) -> Path:
    fig.savefig(path)
    return path


class FrameRecorder:
    """Collects rendered frames every ``every`` steps and writes a GIF (Pillow) or MP4
    (imageio-ffmpeg, the ``video`` extra)."""

    def __init__(self, path: str | Path, every: int = 2, width: int = 640, fps: int = 10) -> None:
        self.path = Path(path)
        if self.path.suffix.lower() not in (".gif", ".mp4"):
            raise ValueError(f"--record must end in .gif or .mp4, got {self.path.name!r}")
        if self.path.suffix.lower() == ".mp4":
            try:
                import imageio_ffmpeg  # noqa: F401
            except ImportError as err:
                raise ValueError("MP4 needs imageio-ffmpeg: pip install 'aeroground[video]' "
                                 "(or record a .gif)") from err
        self.every, self.width, self.fps = every, width, fps
        self.frames: list[Array] = []
        self._count = 0

    def __call__(self, env: Any) -> None:
        if self._count % self.every == 0:
            self.frames.append(self._resize(env.render()))
        self._count += 1

    def _resize(self, frame: Array) -> Array:
        from PIL import Image

        h, w = frame.shape[:2]
        if w <= self.width:
            return frame
        image = Image.fromarray(frame).resize((self.width, round(h * self.width / w)),
                                              Image.Resampling.LANCZOS)
        return np.asarray(image)

    def save(self) -> Path:
        if not self.frames:
            raise ValueError("no frames recorded")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path.suffix.lower() == ".gif":
            from PIL import Image

            images = [Image.fromarray(f).quantize(colors=64, dither=Image.Dither.NONE)
                      for f in self.frames]
            images[0].save(self.path, save_all=True, append_images=images[1:],
                           duration=round(1000 / self.fps), loop=0, optimize=True)
        else:
            import imageio.v2 as imageio

            imageio.mimwrite(self.path, self.frames, fps=self.fps)
        return self.path
