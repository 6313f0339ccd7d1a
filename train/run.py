"""``aeroground run``: episodes of one policy in the default scenario, with a summary table,
optional animation and plots."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from tqdm import tqdm

import aeroground_env
from agents.registry import make_policy
from shields import CBFShield
from train.cli import env_config_from_args, shield_config_from_args
from train.report import FrameRecorder, aggregate, json_ready, save_plots, summary_table
from train.rollout import EpisodeMetrics, run_episode


def run_command(args: argparse.Namespace) -> int:
    """Run ``args.episodes`` episodes and report them (see ``aeroground run --help``)."""
    config = env_config_from_args(args)
    recorder = (FrameRecorder(args.record, every=args.record_every, width=args.record_width)
                if args.record else None)
    render_mode = "rgb_array" if recorder else None
    env = CBFShield(aeroground_env.parallel_env(config=config, render_mode=render_mode),
                    shield_config_from_args(args, enabled=args.shield))
    policy = make_policy(args.policy, env, seed=args.seed)
    episodes: list[EpisodeMetrics] = []
    bar = tqdm(total=args.episodes * config.max_cycles, unit="step", disable=None,
               file=sys.stderr, desc=f"{args.policy}, shield {'on' if args.shield else 'off'}")
    for k in range(args.episodes):
        record = recorder if (recorder is not None and k == 0) else None

        def on_step(e: CBFShield, record: FrameRecorder | None = record) -> None:
            bar.update(1)
            if record is not None:
                record(e)

        episodes.append(run_episode(env, policy, args.seed + k,
                                    keep_trace=bool(args.plots) and k == 0, on_step=on_step))
        bar.update(config.max_cycles * (k + 1) - bar.n)
    bar.close()
    env.close()
    agg = aggregate(episodes)
    written: list[str] = []
    if recorder is not None:
        written.append(str(recorder.save()))
    if args.plots:
        written += [str(p) for p in save_plots(episodes[0], args.plots)]
    if args.json:
        payload: dict[str, Any] = {
            "command": "run", "policy": args.policy, "shield": args.shield,
            "config": {"n_pairs": config.n_pairs, "uav_model": config.uav_model,
                       "landing_time": config.landing_time, "max_cycles": config.max_cycles,
                       "backend": args.backend, "seed": args.seed},
            "summary": agg, "episodes": [m.as_dict() for m in episodes], "files": written,
        }
        print(json.dumps(json_ready(payload), indent=2))
    else:
        title = (f"policy {args.policy}, shield {'on' if args.shield else 'off'}, "
                 f"N = {config.n_pairs} pairs, {config.uav_model} UAVs, "
                 f"{args.episodes} episode(s) from seed {args.seed}")
        print(summary_table(agg, title))
        for path in written:
            print(f"wrote {path}")
    return 0
