"""The ``aeroground`` command line: ``run | train | compare | bench | stress | attacks``.

Every subcommand documents itself (``aeroground <cmd> --help``) and prints one JSON object with
``--json``. Bad arguments give a one-line error and exit status 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import itertools
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NoReturn

from aeroground_env.config import UAV_MODELS
from shields.link import WATCHDOG_SLACK, LinkConfig
from train.interrupt import TrainingInterrupted
from train.world_options import (
    add_world_arguments,
    env_config_from_args,
    int_list,
    positive_int,
    shield_config_from_args,
)

RL_MODULES = ("stable_baselines3", "torch")  # what `train` needs (the rl extra)


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (no usage dump)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def on_off(text: str) -> bool:
    if text not in ("on", "off"):
        raise argparse.ArgumentTypeError(f"must be 'on' or 'off', got {text!r}")
    return text == "on"


def float_list(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected numbers like 0,0.1, got {text!r}") from None


def word_list(choices: Sequence[str]) -> Callable[[str], tuple[str, ...]]:
    def parse(text: str) -> tuple[str, ...]:
        values = tuple(text.split(","))
        bad = [v for v in values if v not in choices]
        if bad:
            raise argparse.ArgumentTypeError(f"{bad} not in {tuple(choices)}")
        return values

    return parse


def policy_list(text: str) -> tuple[str, ...]:
    """Built-in policy names, the nominal controller with other gains (``nominal:GAINS``), PPO
    checkpoint paths (``.zip``), RLlib checkpoint directories (``rllib:PATH``) or BenchMARL
    policy directories (``benchmarl:PATH``), checked before anything runs."""
    from agents.nominal import NominalGains
    from agents.registry import BENCHMARL_PREFIX, BUILTIN, NOMINAL_PREFIX, RLLIB_PREFIX

    values = tuple(text.split(","))
    for v in values:
        if v.startswith(NOMINAL_PREFIX):
            try:
                NominalGains.parse(v[len(NOMINAL_PREFIX):])
            except ValueError as e:
                raise argparse.ArgumentTypeError(str(e)) from None
    prefixed = [v for v in values for p in (RLLIB_PREFIX, BENCHMARL_PREFIX, NOMINAL_PREFIX)
                if v.startswith(p) and len(v) > len(p)]
    bad = [v for v in values if v not in BUILTIN and not v.endswith(".zip") and v not in prefixed]
    if bad:
        raise argparse.ArgumentTypeError(
            f"{bad}: use {BUILTIN}, {NOMINAL_PREFIX}NAME=VALUE:..., checkpoint paths (.zip), "
            f"{RLLIB_PREFIX}DIR or {BENCHMARL_PREFIX}DIR")
    return values


def on_off_list(text: str) -> tuple[bool, ...]:
    return tuple(on_off(x) for x in text.split(","))


def add_campaign_arguments(parser: argparse.ArgumentParser, episodes_file: str,
                           engine: bool = True) -> None:
    """``--resume`` (and ``--engine``) of the commands that write one row per episode."""
    parser.add_argument("--resume", action="store_true",
                        help=f"keep the episodes already in {episodes_file} and run only the "
                        "missing ones (after Ctrl-C, a crash or a closed terminal)")
    if engine:
        parser.add_argument("--engine", choices=("process", "ray"), default="process",
                            help="process: this process or --jobs worker processes; ray: a "
                            "local Ray with --jobs CPUs, or the cluster in RAY_ADDRESS (same "
                            "results)")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="aeroground", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    _add_run(sub)
    _add_train(sub)
    _add_compare(sub)
    _add_stress(sub)
    _add_bench(sub)
    _add_attacks(sub)
    from train import edge

    edge.add_parser(sub)
    return parser


def _add_run(sub: Any) -> None:
    """The ``run`` command."""
    run = sub.add_parser("run", help="run episodes of a policy and print what happened",
                         description="Run a policy in the default scenario (N UAV-UGV pairs, "
                         "tasks then landing on the moving UGVs) and print a summary table.")
    add_world_arguments(run)
    run.add_argument("--seed", type=int, default=0, help="seed of the first episode")
    run.add_argument("--episodes", type=positive_int, default=1, help="episodes (seeds S..)")
    run.add_argument("--policy", default="nominal",
                     help="nominal | nominal:NAME=VALUE:... (other gains) | random | "
                     "adversarial | ppo | path to a PPO .zip | rllib:DIR | benchmarl:DIR")
    run.add_argument("--shield", type=on_off, default=True, help="on | off (default on)")
    run.add_argument("--record", metavar="FILE", help="write an animation (.gif or .mp4)")
    run.add_argument("--record-every", type=positive_int, default=2,
                     help="record one frame every this many steps")
    run.add_argument("--record-width", type=positive_int, default=640,
                     help="width of the recorded frames, pixels")
    run.add_argument("--plots", metavar="DIR", help="write PNG plots of the first episode")
    run.add_argument("--log", metavar="FILE", default=None,
                     help="append one CSV row per finished episode to FILE as it completes "
                     "(the summary is computed from it)")
    add_campaign_arguments(run, "--log FILE", engine=False)
    run.set_defaults(func=_run)


def _add_train(sub: Any) -> None:
    """The ``train`` command."""
    train = sub.add_parser("train", help="train a PPO policy with shielded exploration",
                           description="Train PPO through the shield (on or off): one "
                           "parameter-shared SB3 policy for every agent (--engine sb3), or one "
                           "RLlib module per agent kind on K env runners (--engine rllib).")
    train.set_defaults(func=_train)
    _add_train_arguments(train)


def _add_compare(sub: Any) -> None:
    """The ``compare`` command."""
    comp = sub.add_parser("compare", help="policies with and without the shield, 95%% CIs",
                          description="Evaluate each policy with and without the shield under "
                          "the identical ShieldConfig and the same seeds; print a table and "
                          "write CSV, Markdown and a plot.")
    add_world_arguments(comp, pairs=3)
    comp.add_argument("--episodes", type=positive_int, default=10, help="episodes per setting")
    comp.add_argument("--seed", type=int, default=0, help="seed of the first episode")
    comp.add_argument("--policies", type=policy_list,
                      default=("nominal", "ppo"), help="comma-separated (default nominal,ppo)")
    comp.add_argument("--shield", type=on_off_list, default=(True, False),
                      help="on,off (default both)")
    comp.add_argument("--jobs", type=positive_int, default=1,
                      help="worker processes (or CPUs of a local Ray; default 1)")
    add_campaign_arguments(comp, "compare_episodes.csv")
    comp.add_argument("--out", default="compare", help="directory for CSV, Markdown and plot")
    comp.set_defaults(func=_compare)


def _add_stress(sub: Any) -> None:
    """The ``stress`` command."""
    stress = sub.add_parser("stress", help="fault campaign of the Watcher's lossy, late link",
                            description="Run a grid of link faults x policies x N, with and "
                            "without the age-aware margin, and report safety per cell.")
    stress.add_argument("--latency", type=int_list, default=(0, 1, 2, 5, 10),
                        help="latencies in steps, comma-separated (default 0,1,2,5,10)")
    stress.add_argument("--loss", type=float_list, default=(0.0, 0.1, 0.3, 0.5),
                        help="loss probabilities (default 0,0.1,0.3,0.5)")
    stress.add_argument("--policies", type=word_list(("nominal", "random", "adversarial", "ppo")),
                        default=("nominal", "random", "adversarial"),
                        help="nominal,random,adversarial (default) and/or ppo")
    stress.add_argument("--pairs", type=int_list, default=(2, 5, 10), help="values of N")
    stress.add_argument("--margin", type=on_off_list, default=(True, False),
                        help="age-aware margin: on,off (default both)")
    stress.add_argument("--uav-model", type=word_list(UAV_MODELS), default=("kinematic",),
                        help="UAV models, comma-separated")
    stress.add_argument("--seeds", type=positive_int, default=2, help="episodes per cell")
    stress.add_argument("--max-cycles", type=positive_int, default=300, help="steps/episode")
    stress.add_argument("--landing-time", type=float, default=7.5, help="landing signal, s")
    stress.add_argument("--max-age", type=positive_int, default=LinkConfig.max_age,
                        help=f"the links' watchdog age, steps (LinkConfig.max_age; default: "
                             f"{WATCHDOG_SLACK} past each link's design age)")
    stress.add_argument("--jobs", type=positive_int, default=2,
                        help="worker processes (or CPUs of a local Ray)")
    add_campaign_arguments(stress, "stress_episodes.csv")
    stress.add_argument("--out", default="stress", help="directory for CSV, Markdown, heat map")
    stress.add_argument("--json", action="store_true", help="print one JSON object")
    stress.set_defaults(func=_stress)


def _int_list_or_none(text: str) -> tuple[int, ...]:
    """``int_list``, or ``none`` for the empty list."""
    return () if text.strip().lower() == "none" else int_list(text)


def _add_bench(sub: Any) -> None:
    """The ``bench`` command."""
    bench = sub.add_parser("bench", help="speed of the env and the shield vs N, vs mpe2, and of "
                           "the vector envs (--vector)",
                           description="Measure env, Watcher and QP (fast, clarabel, cvxpy) "
                           "times side by side for several N, and mpe2 simple_spread. With "
                           "--vector, also the agent-steps/s of the PettingZoo env, the "
                           "SuperSuit-style path, the per-copy vector env and vector_env (the "
                           "batched world) for several B, shielded and unshielded, each with its "
                           "ratio to the SuperSuit path, and the vector_env-vs-SuperSuit line of "
                           "the acceptance target (benchmarks.vector).")
    bench.add_argument("--pairs", type=int_list, default=None,
                       help="values of N of the env/shield table (default 2,10,50,100,1000; "
                       "--quick: 2,10)")
    bench.add_argument("--models", type=word_list(UAV_MODELS), default=UAV_MODELS,
                       help="UAV models, of both tables (default both)")
    bench.add_argument("--steps", type=positive_int, default=None,
                       help="timed steps per config of the env/shield table (default 40; "
                       "--quick: 10)")
    bench.add_argument("--crowd-pairs", type=_int_list_or_none, default=None,
                       help="values of N of the crowd rows, or 'none': the shield's cost per "
                       "agent in a room 2.14x the default density (no home jitter, cells 2.5%% "
                       "above the narrowest the env accepts) against the default room "
                       "(default 1000 where --pairs has it, else none)")
    bench.add_argument("--vector", action="store_true",
                       help="also the vector-env table and the vector_env-vs-SuperSuit line "
                       "(a few minutes by default, each row's peak memory from a fresh "
                       "process; --quick: under a minute, no memory column)")
    bench.add_argument("--vector-only", action="store_true",
                       help="the vector-env table alone (implies --vector)")
    bench.add_argument("--vector-pairs", type=int_list, default=None,
                       help="values of N of the vector-env table (default 3,10; --quick: 3)")
    bench.add_argument("--vector-batches", type=int_list, default=None,
                       help="B of vector_env (default 1,8,64,256; --quick: 1,8,64)")
    bench.add_argument("--vector-seconds", type=float, default=None,
                       help="timed seconds per vector-env row (default 2; --quick: 0.4)")
    bench.add_argument("--quick", action="store_true",
                       help="short settings for both tables (see the defaults above)")
    bench.add_argument("--json", action="store_true", help="print one JSON object")
    bench.set_defaults(func=_bench)


def _add_attacks(sub: Any) -> None:
    """The ``attacks`` command."""
    attacks = sub.add_parser(
        "attacks", add_help=False,
        help="red-team campaign: policies written to break the shield, judged from geometry",
        description="The attack campaign of train.attacks (aeroground attacks --help).")
    attacks.add_argument("options", nargs=argparse.REMAINDER,
                         help="options of python -m train.attacks (main() hands them over)")


def _add_train_arguments(parser: argparse.ArgumentParser) -> None:
    from train import benchmarl_config, rllib  # light: the rl imports happen in train()
    from train.ppo import add_arguments

    parser.add_argument("--engine", choices=("sb3", "rllib", "benchmarl"), default="sb3",
                        help="sb3: SuperSuit + stable-baselines3, one shared policy; rllib: Ray "
                        "RLlib, one module per agent kind; benchmarl: BenchMARL's --algorithm, "
                        "one actor per agent kind (default sb3)")
    parser.add_argument("--resume", metavar="DIR", default=None,
                        help="continue the run saved in DIR (stopped by Ctrl-C / SIGTERM, or "
                        "killed: from its latest resume point) with its own settings, to its "
                        "total step count; --engine, --progress-bar and --json may be given "
                        "with it, and any option at the value the run saved (another value is "
                        "refused by name)")
    add_arguments(parser)
    rllib.add_arguments(parser)
    benchmarl_config.add_arguments(parser)
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def _missing(command: str, reason: str) -> int:
    print(f"aeroground {command}: error: needs the 'rl' extra ({reason}); "
          f"pip install 'aeroground[rl]'", file=sys.stderr)
    return 2


def _run(args: argparse.Namespace) -> int:
    from train.run import run_command

    return run_command(args)


def _train(args: argparse.Namespace) -> int:
    if args.engine != "sb3" and getattr(args, "more_pairs", None):
        raise ValueError(f"--more-pairs trains one SB3 policy on several crowd sizes; "
                         f"--engine {args.engine} trains at --pairs only")
    if args.engine == "benchmarl":  # before the resume check: it has no resume state
        return _train_benchmarl(args)
    if args.resume is not None:
        _check_resume_alone(args)
    if args.engine == "rllib":
        from train import rllib

        rllib_config = rllib.config_from_args(args)
        if importlib.util.find_spec("ray") is None:
            print("aeroground train: error: --engine rllib needs Ray RLlib (no module ray); "
                  "pip install 'aeroground[rllib]'", file=sys.stderr)
            return 2
        rllib_result = (rllib.train(rllib_config) if args.resume is None
                        else rllib.resume(args.resume, progress_bar=args.progress_bar))
        _emit(args, rllib_result.as_dict(), rllib_result.summary())
        return 0
    from train.ppo import config_from_args, resume, train

    config = config_from_args(args)
    absent = [m for m in RL_MODULES if importlib.util.find_spec(m) is None]
    if absent:
        return _missing("train", f"no module {', '.join(absent)}")
    result = (train(config) if args.resume is None
              else resume(args.resume, progress_bar=args.progress_bar))
    _emit(args, result.as_dict(), result.summary())
    return 0


def _train_benchmarl(args: argparse.Namespace) -> int:
    from train.benchmarl_config import config_from_args

    if args.resume is not None:
        raise ValueError("--resume is not available with --engine benchmarl (BenchMARL runs "
                         "restart from their own checkpoint: benchmarl's restore_file)")
    config = config_from_args(args)
    absent = [m for m in ("benchmarl", "torchrl", "torch") if importlib.util.find_spec(m) is None]
    if absent:
        print(f"aeroground train: error: --engine benchmarl needs BenchMARL (no module "
              f"{', '.join(absent)}); pip install 'aeroground[benchmarl]' (its own environment: "
              f"make test-benchmarl)", file=sys.stderr)
        return 2
    from train.benchmarl_engine import train as train_benchmarl

    result = train_benchmarl(config)
    _emit(args, result.as_dict(), result.summary())
    return 0


def _check_resume_alone(args: argparse.Namespace) -> None:
    """``--resume`` takes the saved run's settings: an option given with it must equal what
    the run saved; any other is refused by name (whatever the parser's default)."""
    from train.resume import read_state

    allowed = {"resume", "engine", "progress_bar", "json", "func", "command", "argv"}
    given = sorted(_given_options(args) - allowed)
    if not given:
        return
    saved = read_state(args.resume, args.engine).config
    differ = [name for name in given if name not in saved
              or not _same_value(getattr(args, name), saved[name])]
    if differ:
        shown = ", ".join(f"--{k.replace('_', '-')} (saved: {saved.get(k, 'none')!r})"
                          for k in differ)
        raise ValueError(f"--resume continues the saved run with its own settings; drop "
                         f"{shown}")


def _given_options(args: argparse.Namespace) -> set[str]:
    """The train options written on the command line (``args.argv``, set by :func:`main`;
    without it, those that differ from the parser's defaults)."""
    parser = _Parser(prog="aeroground train")
    _add_train_arguments(parser)
    argv = getattr(args, "argv", None)
    if argv is None:
        defaults = vars(parser.parse_args([]))
        return {k for k, v in vars(args).items() if k in defaults and v != defaults[k]}
    for action in parser._actions:  # parse again with no defaults: only what was written
        action.default = argparse.SUPPRESS
    words = list(argv)
    words = words[words.index("train") + 1:] if "train" in words else words
    return set(vars(parser.parse_args(words)))


def _same_value(given: object, saved: object) -> bool:
    """Whether a command-line value equals a saved (JSON) one: sequences by their items."""
    if isinstance(given, (list, tuple)) and isinstance(saved, (list, tuple)):
        return list(given) == list(saved)
    return given == saved


def _compare(args: argparse.Namespace) -> int:
    from train.compare import EPISODES_FILE, compare, markdown, write_outputs
    from train.report import json_ready

    episodes = Path(args.out) / EPISODES_FILE
    rows = compare(env_config_from_args(args), shield_config_from_args(args), args.policies,
                   args.shield, args.episodes, args.seed, episodes_file=episodes,
                   resume=args.resume, engine=args.engine, jobs=args.jobs)
    files = [episodes, *write_outputs(rows, args.out)]
    payload = {"command": "compare", "policies": list(args.policies),
               "rows": [{"policy": r.policy, "shield": r.shield, "episodes": r.episodes,
                         **{k: dataclasses.asdict(e) for k, e in r.estimates.items()}}
                        for r in rows],
               "files": [str(f) for f in files]}
    text = markdown(rows) + "\n" + "\n".join(f"wrote {f}" for f in files)
    _emit(args, json_ready(payload), text)
    return 0


def _stress(args: argparse.Namespace) -> int:
    from train.stress import (
        EPISODES_FILE,
        StressConfig,
        group,
        markdown,
        run_campaign,
        write_outputs,
    )

    if any(p < 1 for p in args.pairs):
        raise ValueError(f"--pairs must be positive, got {args.pairs}")
    config = StressConfig(latencies=args.latency, losses=args.loss, policies=args.policies,
                          pairs=args.pairs, margins=args.margin, uav_models=args.uav_model,
                          seeds=args.seeds, max_cycles=args.max_cycles,
                          landing_time=args.landing_time, max_age=args.max_age, jobs=args.jobs,
                          engine=args.engine)
    for latency, loss in itertools.product(config.latencies, config.losses):
        # a clear error before the campaign starts
        LinkConfig(latency=latency, loss=loss, max_age=config.max_age)
    results = run_campaign(config, Path(args.out) / EPISODES_FILE, resume=args.resume)
    files = [Path(args.out) / EPISODES_FILE, *write_outputs(results, args.out)]
    rows = group(results, ("margin", "latency", "loss"))
    payload = {"command": "stress", "config": dataclasses.asdict(config),
               "cells": [dataclasses.asdict(r) for r in results], "files": [str(f) for f in files]}
    from train.report import json_ready

    text = markdown(rows, ("margin", "latency", "loss")) + "\n" + "\n".join(
        f"wrote {f}" for f in files)
    _emit(args, json_ready(payload), text)
    return 0


def _checkout_benchmarks() -> None:
    """Make the speed benchmarks importable: they are developer scripts of a source checkout
    (``benchmarks/``, not installed), found beside this package in an editable install."""
    root = Path(__file__).resolve().parents[1]
    if not (root / "benchmarks" / "bench.py").is_file():
        raise ValueError("the speed benchmarks are scripts of a source checkout (benchmarks/, "
                         "not installed): run aeroground bench from an editable install of "
                         "the repository (pip install -e .), or python -m benchmarks.bench there")
    if str(root) not in sys.path:
        sys.path.insert(0, str(root))


def _bench(args: argparse.Namespace) -> int:
    _checkout_benchmarks()
    from benchmarks import vector
    from benchmarks.bench import BenchConfig, run_bench, table

    quick = args.quick
    pairs = args.pairs or ((2, 10) if quick else BenchConfig.pairs)
    cfg = vector.QUICK if quick else vector.VectorBenchConfig()
    seconds = cfg.seconds if args.vector_seconds is None else args.vector_seconds
    cfg = dataclasses.replace(cfg, models=args.models, pairs=args.vector_pairs or cfg.pairs,
                              batches=args.vector_batches or cfg.batches, seconds=seconds)
    crowd = tuple(dict.fromkeys(  # each N once
        (n for n in pairs if n == 1000) if args.crowd_pairs is None else args.crowd_pairs))
    if any(p < 1 for p in (*pairs, *cfg.pairs, *crowd)):
        raise ValueError(f"--pairs, --vector-pairs and --crowd-pairs must be positive, got "
                         f"{pairs}, {cfg.pairs}, {crowd}")
    if any(b < 1 for b in cfg.batches):
        raise ValueError(f"--vector-batches must be positive, got {cfg.batches}")
    if cfg.seconds <= 0:
        raise ValueError(f"--vector-seconds must be positive, got {cfg.seconds}")
    payload: dict[str, Any] = {}
    texts = []
    if not args.vector_only:
        payload = run_bench(BenchConfig(pairs=pairs, models=args.models, crowd_pairs=crowd,
                                        steps=args.steps or (10 if quick else 40)))
        texts.append(table(payload))
    if args.vector or args.vector_only:
        payload["vector"] = result = vector.run(cfg)
        texts.append("vector envs, agent-steps/s (benchmarks.vector):\n" + vector.table(result))
    _emit(args, payload, "\n\n".join(texts))
    return 0


def _emit(args: argparse.Namespace, payload: dict[str, Any], text: str) -> None:
    import json

    print(json.dumps(payload, indent=2, default=str) if args.json else text)


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["attacks"]:  # its own parser (argparse's REMAINDER drops leading options)
        from train.attacks import main as attacks_main

        return attacks_main(argv[1:])
    parser = build_parser()
    args = parser.parse_args(argv)
    args.argv = argv  # what was written (train --resume compares it with the saved run)
    try:
        return int(args.func(args))
    except TrainingInterrupted as stopped:  # a long command stopped by a signal, work saved
        print(stopped.info.message(), file=sys.stderr)
        return stopped.info.exit_status
    except (ValueError, FileNotFoundError) as err:
        print(f"aeroground {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
