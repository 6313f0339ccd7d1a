"""``aeroground run``: episodes of one policy in the default scenario, with a summary table,
optional animation and plots, and (``--log FILE``) one CSV row per episode as it completes."""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from typing import Any

from tqdm import tqdm

import aeroground_env
from agents.registry import make_policy
from shields import CBFShield
from shields.qp import resolve
from train.campaign import EpisodeLog, Schema
from train.heap import frozen_heap
from train.interrupt import Interrupted, StopRequest, TrainingInterrupted
from train.report import (
    EPISODE_FIELDS,
    FrameRecorder,
    json_ready,
    metrics_from_row,
    metrics_row,
    save_plots,
    summarize,
    summary_table,
)
from train.rollout import EpisodeMetrics, run_episode
from train.world_options import env_config_from_args, shield_config_from_args

RUN_FIXED: tuple[tuple[str, str], ...] = (
    ("policy", "str"), ("shield", "bool"), ("pairs", "int"), ("uav_model", "str"),
    ("landing_time", "float"), ("max_cycles", "int"), ("backend", "str"), ("pairwise", "str"))
"""The settings every row of an ``aeroground run --log`` file shares."""
RUN_SCHEMA = Schema(key=(("seed", "int"),), fixed=RUN_FIXED,
                    values=tuple(f for f in EPISODE_FIELDS if f[0] != "seed"))
"""``aeroground run --log FILE``: one row per episode, keyed by its seed."""


def run_command(args: argparse.Namespace) -> int:
    """Run ``args.episodes`` episodes and report them (see ``aeroground run --help``).

    With ``--log FILE`` every finished episode is appended to FILE as it completes and the
    summary is computed from its rows; ``--resume`` runs only the seeds not in it yet (the
    first episode is rerun, unlogged, when ``--record`` or ``--plots`` need its trace).
    SIGINT / SIGTERM then stop after the current episode.
    """
    if args.resume and not args.log:
        raise ValueError("--resume needs --log FILE (the file of the episodes to keep)")
    config = env_config_from_args(args)
    recorder = (FrameRecorder(args.record, every=args.record_every, width=args.record_width)
                if args.record else None)
    render_mode = "rgb_array" if recorder else None
    env = CBFShield(aeroground_env.parallel_env(config=config, render_mode=render_mode),
                    shield_config_from_args(args, enabled=args.shield))
    policy = make_policy(args.policy, env, seed=args.seed)
    fixed = {"policy": args.policy, "shield": args.shield, "pairs": config.n_pairs,
             "uav_model": config.uav_model, "landing_time": config.landing_time,
             "max_cycles": config.max_cycles, "backend": resolve(args.backend),
             "pairwise": args.pairwise}
    with frozen_heap():  # each step's info dicts: train/heap.py
        episodes, first = _run_seeds(args, env, policy, config.max_cycles, recorder, fixed)
    env.close()
    _report(args, config, episodes, first, recorder)
    return 0


def _run_seeds(args: argparse.Namespace, env: CBFShield, policy: Any, max_cycles: int,
               recorder: FrameRecorder | None,
               fixed: dict[str, Any]) -> tuple[list[EpisodeMetrics], EpisodeMetrics | None]:
    """The episodes of ``run_command`` (logged and resumed with ``--log``): every seed's
    metrics and the first episode's (traced when plotted or recorded; None when skipped)."""
    seeds = [args.seed + k for k in range(args.episodes)]
    first: EpisodeMetrics | None = None
    # Ctrl-C stops after the current episode when there is a file to keep it in
    stopper = StopRequest() if args.log else contextlib.nullcontext(StopRequest())
    with EpisodeLog(args.log, RUN_SCHEMA, fixed, args.resume) as log, stopper as stop:
        bar = tqdm(total=args.episodes * max_cycles, unit="step", disable=None,
                   file=sys.stderr, desc=f"{args.policy}, shield {'on' if args.shield else 'off'}")
        for k, seed in enumerate(seeds):
            if stop:
                bar.close()
                raise TrainingInterrupted(Interrupted(
                    command="aeroground run", signal_name=stop.signal_name or "signal",
                    progress=f"{len(seeds) - len(log.missing((s,) for s in seeds))}/"
                    f"{len(seeds)} episodes", saved=str(args.log),
                    resume="the same command with --resume", exit_status=stop.exit_status()))
            needs_trace = k == 0 and (recorder is not None or bool(args.plots))
            if (seed,) in log and not needs_trace:
                continue
            record = recorder if (recorder is not None and k == 0) else None

            def on_step(e: CBFShield, record: FrameRecorder | None = record) -> None:
                bar.update(1)
                if record is not None:
                    record(e)

            metrics = run_episode(env, policy, seed, keep_trace=bool(args.plots) and k == 0,
                                  on_step=on_step)
            first = metrics if k == 0 else first
            if (seed,) not in log:
                log.append(metrics_row(metrics))
            bar.update(max_cycles * (k + 1) - bar.n)
        bar.close()
        episodes = [metrics_from_row(row) for row in log.rows((s,) for s in seeds)]
    return episodes, first


def _report(args: argparse.Namespace, config: Any, episodes: list[EpisodeMetrics],
            first: EpisodeMetrics | None, recorder: FrameRecorder | None) -> None:
    """Write the recording and plots, then print the summary (a table, or ``--json``)."""
    summary = summarize(episodes)
    written: list[str] = []
    if recorder is not None:
        written.append(str(recorder.save()))
    if args.plots:
        assert first is not None  # the first episode always runs when it is plotted
        written += [str(p) for p in save_plots(first, args.plots)]
    if args.json:
        payload: dict[str, Any] = {
            "command": "run", "policy": args.policy, "shield": args.shield,
            "config": {"n_pairs": config.n_pairs, "uav_model": config.uav_model,
                       "landing_time": config.landing_time, "max_cycles": config.max_cycles,
                       "backend": resolve(args.backend), "seed": args.seed},
            "summary": summary.as_dict(), "episodes": [m.as_dict() for m in episodes],
            "files": written,
        }
        print(json.dumps(json_ready(payload), indent=2))
    else:
        title = (f"policy {args.policy}, shield {'on' if args.shield else 'off'}, "
                 f"N = {config.n_pairs} pairs, {config.uav_model} UAVs, "
                 f"{args.episodes} episode(s) from seed {args.seed}")
        print(summary_table(summary, title))
        for path in written:
            print(f"wrote {path}")
