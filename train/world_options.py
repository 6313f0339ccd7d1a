"""Command-line options shared by the commands that build an env and a shield (``aeroground
run`` and ``compare``), and the :class:`EnvConfig` / :class:`ShieldConfig` they describe."""

from __future__ import annotations

import argparse
from typing import Any

from aeroground_env.config import UAV_MODELS, EnvConfig
from shields.config import BACKENDS, PAIRWISE_MODES, ShieldConfig
from shields.link import LinkConfig


def positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text}")
    return value


def int_list(text: str) -> tuple[int, ...]:
    try:
        values = tuple(int(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected integers like 0,2,5, got {text!r}") from None
    if any(v < 0 for v in values):
        raise argparse.ArgumentTypeError(f"expected non-negative integers, got {text!r}")
    return values


def room_size(text: str) -> tuple[float, float]:
    try:
        lx, ly = (float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected LX,LY in metres like 12,9, got {text!r}") from None
    return lx, ly


def probability(text: str) -> float:
    value = float(text)
    if not 0.0 <= value < 1.0:
        raise argparse.ArgumentTypeError(f"must be a probability in [0, 1), got {text}")
    return value


def add_world_arguments(parser: argparse.ArgumentParser, pairs: int = 4) -> None:
    """Options shared by the commands that build an env and a shield."""
    parser.add_argument("--pairs", type=positive_int, default=pairs,
                        help=f"number N of UAV-UGV pairs (default {pairs})")
    parser.add_argument("--uav-model", choices=UAV_MODELS, default="dynamic",
                        help="UAV model: rigid body + low-level controller, or p' = u")
    parser.add_argument("--landing-time", type=float, default=None,
                        help="time of the landing signal, s (default: EnvConfig's 15 s)")
    parser.add_argument("--max-cycles", type=positive_int, default=None,
                        help="steps before truncation (default: EnvConfig's 800)")
    parser.add_argument("--room-size", type=room_size, default=None,
                        help="the room's LX,LY, m (EnvConfig.room_size; default: sized from N "
                        "and cell_size, 3 m per pair); refused if it cannot hold N cells")
    parser.add_argument("--latency", type=int, default=0,
                        help="the Watcher's link: delay of its data, steps (LinkConfig.latency; "
                        "default 0, the ideal link)")
    parser.add_argument("--loss", type=probability, default=0.0,
                        help="the Watcher's link: probability that a message is lost "
                        "(LinkConfig.loss; default 0)")
    parser.add_argument("--backend", choices=BACKENDS, default="auto",
                        help="QP solver (auto: compiled where numba has it cached, else fast)")
    parser.add_argument("--pairwise", choices=PAIRWISE_MODES, default="shared",
                        help="how two filtered agents share a barrier (ShieldConfig.pairwise)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def env_config_from_args(args: argparse.Namespace) -> EnvConfig:
    changes: dict[str, Any] = {"n_pairs": args.pairs, "uav_model": args.uav_model}
    if args.landing_time is not None:
        changes["landing_time"] = args.landing_time
    if args.max_cycles is not None:
        changes["max_cycles"] = args.max_cycles
    if args.room_size is not None:
        changes["room_size"] = args.room_size
    return EnvConfig(**changes)


def shield_config_from_args(args: argparse.Namespace, enabled: bool = True) -> ShieldConfig:
    return ShieldConfig(backend=args.backend, enabled=enabled, pairwise=args.pairwise,
                        link=LinkConfig(latency=args.latency, loss=args.loss))
