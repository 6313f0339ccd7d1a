"""The ``aeroground`` command line: ``run | train | compare | bench | stress``.

Every subcommand documents itself (``aeroground <cmd> --help``) and prints one JSON object with
``--json``. Bad arguments give a one-line error and exit status 2.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from typing import Any, NoReturn

from aeroground_env.config import UAV_MODELS, EnvConfig
from shields.config import BACKENDS, ShieldConfig


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (no usage dump)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text}")
    return value


def on_off(text: str) -> bool:
    if text not in ("on", "off"):
        raise argparse.ArgumentTypeError(f"must be 'on' or 'off', got {text!r}")
    return text == "on"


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
    parser.add_argument("--backend", choices=BACKENDS, default="fast", help="QP solver")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def env_config_from_args(args: argparse.Namespace) -> EnvConfig:
    changes: dict[str, Any] = {"n_pairs": args.pairs, "uav_model": args.uav_model}
    if args.landing_time is not None:
        changes["landing_time"] = args.landing_time
    if args.max_cycles is not None:
        changes["max_cycles"] = args.max_cycles
    return EnvConfig(**changes)


def shield_config_from_args(args: argparse.Namespace, enabled: bool = True) -> ShieldConfig:
    return ShieldConfig(backend=args.backend, enabled=enabled)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="aeroground", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    run = sub.add_parser("run", help="run episodes of a policy and print what happened",
                         description="Run a policy in the default scenario (N UAV-UGV pairs, "
                         "tasks then landing on the moving UGVs) and print a summary table.")
    add_world_arguments(run)
    run.add_argument("--seed", type=int, default=0, help="seed of the first episode")
    run.add_argument("--episodes", type=positive_int, default=1, help="episodes (seeds S..)")
    run.add_argument("--policy", default="nominal",
                     help="nominal | random | adversarial | ppo | path to a PPO .zip")
    run.add_argument("--shield", type=on_off, default=True, help="on | off (default on)")
    run.add_argument("--record", metavar="FILE", help="write an animation (.gif or .mp4)")
    run.add_argument("--record-every", type=positive_int, default=2,
                     help="record one frame every this many steps")
    run.add_argument("--plots", metavar="DIR", help="write PNG plots of the first episode")
    run.set_defaults(func=_run)

    train = sub.add_parser("train", help="train a PPO policy with shielded exploration",
                           description="Train one parameter-shared SB3 PPO policy for every "
                           "agent, through the shield (on or off).")
    train.set_defaults(func=_train)
    _add_train_arguments(train)
    return parser


def _add_train_arguments(parser: argparse.ArgumentParser) -> None:
    try:
        from train.ppo import add_arguments
    except ImportError as err:  # the rl extra is missing
        reason = str(err)
        parser.set_defaults(func=lambda _args: _missing("train", reason))
        return
    add_arguments(parser)


def _missing(command: str, reason: str) -> int:
    print(f"aeroground {command}: error: needs the 'rl' extra ({reason}); "
          f"pip install 'aeroground[rl]'", file=sys.stderr)
    return 2


def _run(args: argparse.Namespace) -> int:
    from train.run import run_command

    return run_command(args)


def _train(args: argparse.Namespace) -> int:
    from train.ppo import config_from_args, train

    result = train(config_from_args(args))
    _emit(args, result.as_dict(), str(result))
    return 0


def _emit(args: argparse.Namespace, payload: dict[str, Any], text: str) -> None:
    import json

    print(json.dumps(payload, indent=2, default=str) if args.json else text)


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except (ValueError, FileNotFoundError) as err:
        print(f"aeroground {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
