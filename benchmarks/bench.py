"""``aeroground bench``: speed of the env and of the shield, side by side in one run.

For every N (pairs) and UAV model, in a fresh worker process (so that peak memory is its own):
the env's step alone, the shielded step, the Watcher, and the QP per backend (``fast`` on every
agent; ``clarabel`` and ``cvxpy`` on a sample of agents, one call per agent, as their per-agent
figures need no more), all on the same states of a nominal-policy episode. Then the growth
exponent of the shield's time in N, and PettingZoo MPE's ``simple_spread`` (``mpe2``) at the same
number of agents as a speed peer. Timings are medians over steps; ratios come from one run.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import importlib.util
import multiprocessing as mp
import platform
import resource
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np


@dataclass(frozen=True)
class BenchConfig:
    """What to measure."""

    pairs: tuple[int, ...] = (2, 10, 50, 100, 1000)
    """Numbers N of UAV-UGV pairs."""
    models: tuple[str, ...] = ("kinematic", "dynamic")
    """UAV models."""
    steps: int = 40
    """Timed steps per configuration (after a warm-up)."""
    warmup: int = 15
    """Untimed steps first (the shield then has rows to work on)."""
    sample: int = 24
    """Agents per step given to the slow backends (clarabel, cvxpy)."""
    slow_steps: int = 4
    """Steps on which the slow backends run."""
    mpe_agents_max: int = 200
    """Largest agent count run with mpe2 (its step is O(N^2) in Python)."""
    crowd_pairs: tuple[int, ...] = (1000,)
    """Numbers N of the crowd rows (:class:`CrowdRow`: a room near the densest the env accepts,
    :func:`crowd_kwargs`, against the default one); empty: none."""


@dataclass(frozen=True)
class BenchRow:
    """Figures of one (N, model): times in ms per step unless stated."""

    pairs: int
    model: str
    agents: int
    env_ms: float
    shielded_ms: float
    watcher_ms: float
    fast_ms: float
    fast_us_per_agent: float
    fast_us_per_agent_p99: float
    shield_us_per_agent: float
    whole_shield_us_per_agent: float
    """(shielded step - env step) / agents, the default ``fast`` QP and the summary infos
    (``ShieldConfig(infos="summary")``): Watcher, QP, bookkeeping and the shield's info keys,
    us (the env's own infos are in both steps)."""
    whole_compiled_us_per_agent: float
    """The same with ``ShieldConfig(backend="compiled")`` (nan without numba), us."""
    whole_off_us_per_agent: float
    """The same, ``fast``, with no info table (``infos="off"``: the shield's machinery and
    the ``cost`` / ``clipped`` keys), us."""
    whole_full_us_per_agent: float
    """The same (``compiled`` where numba is, else ``fast``) with the full info table
    (``infos="full"``, the default), on the next ``steps`` steps, us."""
    summary_infos_us_per_agent: float
    """The shield's part of the infos at ``infos="summary"``: the step's report (row statistics)
    and the keys added to the env's dicts, on a step's result, us per agent (target <= 1 at
    N = 1000)."""
    full_infos_us_per_agent: float
    """The same at ``infos="full"``, us per agent."""
    compiled_us_per_agent: float
    """The ``compiled`` QP backend on the same problems, us per agent (nan without numba)."""
    clarabel_us_per_agent: float
    clarabel_us_per_agent_p99: float
    cvxpy_us_per_agent: float
    cvxpy_us_per_agent_p99: float
    agent_steps_per_s: float
    agent_steps_per_s_shielded: float
    peak_mb: float
    """Peak resident memory of this configuration's worker (five envs, every backend), MB."""
    rows_mean: float
    intervened_share: float
    peak_mb_env: float = float("nan")
    """Peak resident memory of a fresh process that only steps the bare env (:func:`_peak`), MB."""
    peak_mb_fast: float = float("nan")
    """The same for the shielded env with the default ``fast`` QP and summary infos, MB."""
    peak_mb_compiled: float = float("nan")
    """The same with ``ShieldConfig(backend="compiled")`` (nan without numba), MB."""


def peak_rss_mb() -> float:
    """This process's peak resident memory, MB: Linux's ``VmHWM``, which starts again at exec
    (``ru_maxrss`` keeps the forking parent's peak across it, so a worker would report at least
    its parent's), else ``ru_maxrss``."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _measure(args: tuple[int, str, BenchConfig]) -> dict[str, Any]:
    """One configuration, in its own process: three loops of ``cfg.steps`` steps each, on the
    same episode (the landing signal comes during the first): (1) the env's, the shielded
    (``fast``) and the compiled-QP shield's steps side by side, nothing else between them (each
    agent's actions computed outside the timed region); (2) the Watcher, the QP per backend on
    the shield's problems, and the shield's summary; (3) steps with every agent's info read."""
    n, model, cfg = args
    envs = _Steps(n, model, cfg)
    for _ in range(cfg.warmup):
        for k in range(5):
            envs.step(k)
    times: dict[str, list[float]] = {"env": [], "shield": [], "fastest": [], "off": []}
    for _ in range(cfg.steps):  # (1)
        for k, name in zip((0, 1, 2, 4), times, strict=True):
            times[name].append(envs.step(k))
    qp = _time_qps(envs, cfg)  # (2)
    infos_us = _time_infos(envs.shielded, 2 * n)
    env_full_t, full_t = [], []  # (3)
    for _ in range(cfg.steps):
        env_full_t.append(envs.step(0))
        full_t.append(envs.step(3))
    agents_n = 2 * n
    med = lambda xs: float(np.median(xs))  # noqa: E731
    p99 = lambda xs: float(np.percentile(xs, 99))  # noqa: E731
    env_t, shield_t, fastest_t = times["env"], times["shield"], times["fastest"]
    watcher_t, fast_t, slow = qp["watcher"], qp["fast"], qp["slow"]
    return asdict(BenchRow(
        pairs=n, model=model, agents=agents_n,
        env_ms=1e3 * med(env_t), shielded_ms=1e3 * med(shield_t), watcher_ms=1e3 * med(watcher_t),
        fast_ms=1e3 * med(fast_t), fast_us_per_agent=1e6 * med(qp["fast_per"]),
        fast_us_per_agent_p99=1e6 * p99(qp["fast_per"]),
        shield_us_per_agent=1e6 * (med(watcher_t) + med(fast_t)) / agents_n,
        whole_shield_us_per_agent=1e6 * (med(shield_t) - med(env_t)) / agents_n,
        whole_compiled_us_per_agent=(1e6 * (med(fastest_t) - med(env_t)) / agents_n
                                     if envs.compiled else float("nan")),
        whole_full_us_per_agent=1e6 * (med(full_t) - med(env_full_t)) / agents_n,
        whole_off_us_per_agent=1e6 * (med(times["off"]) - med(env_t)) / agents_n,
        summary_infos_us_per_agent=infos_us["summary"], full_infos_us_per_agent=infos_us["full"],
        compiled_us_per_agent=(1e6 * med(qp["compiled_per"]) if qp["compiled_per"]
                               else float("nan")),
        clarabel_us_per_agent=1e6 * med(slow["clarabel"]),
        clarabel_us_per_agent_p99=1e6 * p99(slow["clarabel"]),
        cvxpy_us_per_agent=1e6 * med(slow["cvxpy"]),
        cvxpy_us_per_agent_p99=1e6 * p99(slow["cvxpy"]),
        agent_steps_per_s=agents_n / med(env_t),
        agent_steps_per_s_shielded=agents_n / med(shield_t),
        peak_mb=peak_rss_mb(),
        rows_mean=float(np.mean(qp["rows"])), intervened_share=float(np.mean(qp["intervened"])),
    ))


CROWD_MARGIN = 1.025
"""The crowd's cells are this factor wider than the narrowest the env accepts (2 s_g)."""


def crowd_kwargs(n: int, model: str, cfg: BenchConfig) -> dict[str, Any]:
    """The env of the crowd rows: :func:`_env_kwargs` near the densest start geometry the env
    accepts at its default safety radii: no home jitter and cells of ``CROWD_MARGIN`` x 2 s_g,
    2.05 m, 2.14x the default density (the tasks scale with the cell). ``EnvConfig`` refuses
    cell_size - 2 home_jitter <= 2 s_g (episodes must start well inside the safe set): the
    limit is 2.25x the default density, and a room 4x as dense (cells of 1.5 m instead of 3) is
    refused at these radii."""
    from aeroground_env.config import EnvConfig

    cell = round(2 * EnvConfig.s_g * CROWD_MARGIN, 3)
    return {**_env_kwargs(n, model, cfg), "cell_size": cell, "home_jitter": 0.0}


@dataclass(frozen=True)
class CrowdRow:
    """The shield's cost in the crowd (:func:`crowd_kwargs`) against the default room, N pairs,
    one UAV model, stepped side by side in one process (medians over steps; the default
    backend, summary infos)."""

    pairs: int
    model: str
    backend: str
    """What the default QP backend stood for."""
    density: float
    """Agents per m^2 of the crowd over the default room's (cell area ratio)."""
    whole_us_per_agent: float
    """(shielded step - bare step) / agents in the default room, us."""
    whole_us_per_agent_crowd: float
    """The same in the crowd, us."""
    cost_ratio: float
    """whole_us_per_agent_crowd / whole_us_per_agent: the shield's cost per agent, crowd over
    default (the speed issue's target: <= 1.5)."""
    shielded_ms: float
    shielded_ms_crowd: float
    step_ratio: float
    """shielded_ms_crowd / shielded_ms: the shielded step's (env and shield) cost per agent,
    crowd over default (the same N; target <= 1.5 as well)."""
    rows_mean_uav: float
    """The QP's constraint rows per UAV, mean over agents and steps, default room."""
    rows_mean_uav_crowd: float
    intervened_share: float
    """Share of the filtered agents whose action the shield changed, default room."""
    intervened_share_crowd: float


def _measure_crowd(args: tuple[int, str, BenchConfig]) -> dict[str, Any]:
    """One :class:`CrowdRow`, in its own process: the bare and the shielded env of the default
    room and of the crowd (:func:`crowd_kwargs`), each step of the four in turn."""
    import aeroground_env
    from aeroground_env.config import EnvConfig
    from shields import CBFShield, ShieldConfig
    from shields.qp import resolve

    n, model, cfg = args
    shield = ShieldConfig(infos="summary")
    rooms = (_env_kwargs(n, model, cfg), crowd_kwargs(n, model, cfg))
    envs = _Stepper([e for kw in rooms for e in (
        aeroground_env.parallel_env(**kw), CBFShield(aeroground_env.parallel_env(**kw), shield))])
    for _ in range(cfg.warmup):
        for k in range(4):
            envs.step(k)
    times: list[list[float]] = [[], [], [], []]
    rows: list[list[float]] = [[], []]
    intervened: list[list[float]] = [[], []]
    for _ in range(cfg.steps):
        for k in range(4):
            times[k].append(envs.step(k))
        for j in (0, 1):
            summary = envs.envs[2 * j + 1].last_summary
            rows[j].append(summary.rows_mean_uav)
            intervened[j].append(summary.n_intervened / max(summary.n_filtered, 1))
    ms = [1e3 * float(np.median(t)) for t in times]
    whole = [1e3 * (ms[2 * j + 1] - ms[2 * j]) / (2 * n) for j in (0, 1)]
    return asdict(CrowdRow(
        pairs=n, model=model, backend=resolve(shield.backend),
        density=(EnvConfig.cell_size / rooms[1]["cell_size"]) ** 2,
        whole_us_per_agent=whole[0], whole_us_per_agent_crowd=whole[1],
        cost_ratio=whole[1] / whole[0], shielded_ms=ms[1], shielded_ms_crowd=ms[3],
        step_ratio=ms[3] / ms[1],
        rows_mean_uav=float(np.mean(rows[0])), rows_mean_uav_crowd=float(np.mean(rows[1])),
        intervened_share=float(np.mean(intervened[0])),
        intervened_share_crowd=float(np.mean(intervened[1]))))


def _env_kwargs(n: int, model: str, cfg: BenchConfig) -> dict[str, Any]:
    """The env of every measured setting: N pairs, the landing signal during the timed steps, an
    episode longer than the bench."""
    return dict(n_pairs=n, uav_model=model, landing_time=0.6 * cfg.steps * 0.05 + 1.0,
                max_cycles=10 * (cfg.steps + cfg.warmup))


class _Stepper:
    """Envs stepped side by side on the nominal policy's actions (one policy: the envs share
    the config fields it reads), each from its own latest observations."""

    def __init__(self, envs: Sequence[Any]) -> None:
        from agents import NominalPolicy

        self.envs = tuple(envs)
        self.policy = NominalPolicy(self.envs[0])
        self.current = [env.reset(seed=0)[0] for env in self.envs]  # each env's latest

    def step(self, k: int) -> float:
        """Seconds of env k's step on its policy's actions; an episode that ended starts
        again, untimed."""
        env = self.envs[k]
        if not env.agents:
            self.current[k] = env.reset(seed=k + 1)[0]
        actions = self.policy.act(self.current[k])
        t0 = time.perf_counter()
        self.current[k], *_ = env.step(actions)
        return time.perf_counter() - t0


class _Steps(_Stepper):
    """The five envs of a configuration: 0 the bare env, 1 the shielded one
    (``backend="fast"``), 2 the shield with the compiled QP (``fast`` without numba), both with
    summary infos, 3 that one with the full info table, 4 the ``fast`` one with no info
    table."""

    def __init__(self, n: int, model: str, cfg: BenchConfig) -> None:
        import aeroground_env
        from shields import CBFShield, ShieldConfig
        from shields.qp import solve

        kwargs = _env_kwargs(n, model, cfg)
        self.compiled = importlib.util.find_spec("numba") is not None
        raw = aeroground_env.parallel_env(**kwargs)
        self.shielded = CBFShield(aeroground_env.parallel_env(**kwargs),
                                  ShieldConfig(backend="fast", infos="summary"))
        backend = "compiled" if self.compiled else "fast"
        fastest = CBFShield(aeroground_env.parallel_env(**kwargs),
                            ShieldConfig(backend=backend, infos="summary"))
        full = CBFShield(aeroground_env.parallel_env(**kwargs), ShieldConfig(backend=backend))
        off = CBFShield(aeroground_env.parallel_env(**kwargs),
                        ShieldConfig(backend="fast", infos="off"))
        super().__init__((raw, self.shielded, fastest, full, off))
        if self.compiled:  # compile outside the timed steps
            solve(self.shielded.qp_problem(self.policy.act(self.current[1]))[1], "compiled")


def _time_qps(envs: _Steps, cfg: BenchConfig) -> dict[str, Any]:
    """Loop (2) of :func:`_measure`: each step's QPs solved by every backend (the slow ones on
    ``cfg.sample`` agents of the first ``cfg.slow_steps`` steps), then the step itself and
    its summary (the Watcher's time, rows, interventions)."""
    from shields.qp import solve

    shielded = envs.shielded
    out: dict[str, Any] = {"watcher": [], "fast": [], "fast_per": [], "compiled_per": [],
                           "slow": {}, "rows": [], "intervened": []}
    rng = np.random.default_rng(0)
    for k in range(cfg.steps):
        agents, problem, fallback = shielded.qp_problem(envs.policy.act(envs.current[1]))
        t0 = time.perf_counter()
        solve(problem, "fast", fallback=fallback)
        out["fast"].append(time.perf_counter() - t0)
        out["fast_per"].append(out["fast"][-1] / max(len(agents), 1))
        if envs.compiled:
            t0 = time.perf_counter()
            solve(problem, "compiled", fallback=fallback)
            out["compiled_per"].append((time.perf_counter() - t0) / max(len(agents), 1))
        if k < cfg.slow_steps:
            pick = rng.choice(len(agents), size=min(cfg.sample, len(agents)), replace=False)
            for backend in ("clarabel", "cvxpy"):
                solve(problem.subset(pick[:1]), backend)  # build and cache the problem first
                for i in pick:
                    one = problem.subset(np.array([i]))
                    t0 = time.perf_counter()
                    solve(one, backend, fallback=fallback[[i]])
                    out["slow"].setdefault(backend, []).append(time.perf_counter() - t0)
        envs.step(1)
        summary = shielded.last_summary
        out["watcher"].append(summary.watcher_seconds)
        out["rows"].append(summary.rows_mean_uav)
        out["intervened"].append(summary.n_intervened / max(summary.n_filtered, 1))
    return out


def _time_infos(shielded: Any, agents: int, repeats: int = 7) -> dict[str, float]:
    """The shield's part of the last step's infos per level (its report from the step's
    result and rows, and the keys added to fresh env dicts, minus building those), us per
    agent: the median of ``repeats``."""
    from aeroground_env.infos import env_infos
    from shields.infos import extend_infos
    from shields.telemetry import agent_values

    last, base = shielded.last_report, shielded.unwrapped
    rows = np.arange(agents)
    arrays = base.info_arrays  # the env's arrays of the same step
    out = {}
    for level in ("summary", "full"):
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            env_infos(arrays, rows)
            t1 = time.perf_counter()
            report = type(last)(last.result, last.before, last.after,
                                agent_values(last.after, agents), last.policy_clipped)
            extend_infos(env_infos(arrays, rows), rows, report, level)
            times.append(time.perf_counter() - t1 - (t1 - t0))
        out[level] = 1e6 * float(np.median(times)) / agents
    return out


MPE_SPREAD = "simple_spread_v4"
"""The mpe2 module of the speed peer (mpe2 1.2 ships v4 only; v3 went with 1.1)."""


def mpe_simple_spread() -> Any:
    """The mpe2 ``simple_spread`` module, or None when mpe2 is not installed.

    Raises
    ------
    RuntimeError
        mpe2 is installed but has no :data:`MPE_SPREAD`: its API changed (a renamed env must not
        look like a missing extra).
    """
    if importlib.util.find_spec("mpe2") is None:
        return None
    try:
        return importlib.import_module(f"mpe2.{MPE_SPREAD}")
    except ModuleNotFoundError as err:
        version = importlib.metadata.version("mpe2")
        raise RuntimeError(f"mpe2 {version} has no {MPE_SPREAD} (its API changed: {err}); "
                           f"update benchmarks.bench.MPE_SPREAD") from err


def _mpe(agents: int, steps: int) -> dict[str, Any]:
    """mpe2 simple_spread with ``agents`` agents (continuous actions), median step time."""
    spread = mpe_simple_spread()
    if spread is None:
        return {"agents": agents, "mpe_ms": None, "note": "mpe2 not installed"}
    env = spread.parallel_env(N=agents, max_cycles=steps + 5, continuous_actions=True)
    env.reset(seed=0)
    times = []
    for _ in range(steps):
        actions = {a: env.action_space(a).sample() for a in env.agents}
        t0 = time.perf_counter()
        env.step(actions)
        times.append(time.perf_counter() - t0)
    return {"agents": agents, "mpe_ms": 1e3 * float(np.median(times))}


PEAK_SETTINGS: tuple[str, ...] = ("env", "fast", "compiled")
"""What :func:`_peak` steps: the bare env, or the shield with that QP backend."""


def _peak(n: int, model: str, setting: str, cfg: BenchConfig) -> float:
    """Peak resident memory, MB, of this fresh process after it built one env of N pairs
    (``setting``: the bare env, or the shield with the ``fast`` or ``compiled`` backend and
    summary infos) and stepped it ``warmup + steps`` times on the nominal policy's actions:
    the memory beside each figure, interpreter and imports included. nan for ``compiled``
    without numba."""
    if setting == "compiled" and importlib.util.find_spec("numba") is None:
        return float("nan")
    import aeroground_env
    from agents import NominalPolicy

    env = aeroground_env.parallel_env(**_env_kwargs(n, model, cfg))
    if setting != "env":
        from shields import CBFShield, ShieldConfig

        env = CBFShield(env, ShieldConfig(backend=setting, infos="summary"))
    policy = NominalPolicy(env)
    obs, _ = env.reset(seed=0)
    for _ in range(cfg.warmup + cfg.steps):
        if not env.agents:
            obs, _ = env.reset(seed=1)
        obs, *_ = env.step(policy.act(obs))
    return peak_rss_mb()


def peak_in_fresh_interpreter(n: int, model: str, setting: str, cfg: BenchConfig) -> float:
    """:func:`_peak` in a new Python interpreter that imports only what it steps (a ``spawn``
    worker would first import the parent's ``__main__``, the whole command line), MB."""
    return fresh_interpreter_value(
        "from benchmarks.bench import BenchConfig, _peak; "
        f"print(_peak({n}, {model!r}, {setting!r}, BenchConfig(**{asdict(cfg)!r})))",
        f"the peak-memory run of {setting} at N = {n} ({model})")


def fresh_interpreter_value(code: str, what: str) -> float:
    """The number the Python ``code`` prints last, run in a new interpreter from the checkout's
    root; a RuntimeError naming ``what`` (and the end of its stderr) when it fails."""
    done = subprocess.run([sys.executable, "-c", code], cwd=Path(__file__).resolve().parents[1],
                          capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"{what} failed:\n"
                           + "\n".join(done.stderr.strip().splitlines()[-5:]))
    return float(done.stdout.strip().splitlines()[-1])


def _mpe_worker(args: tuple[int, int]) -> dict[str, Any]:
    return _mpe(*args)


def run_bench(config: BenchConfig) -> dict[str, Any]:
    """Every configuration, each in a fresh process, then the derived ratios. The default QP
    backend and the env's kernels (:mod:`aeroground_env.kernels`) are decided first, so that
    every worker takes the same."""
    from aeroground_env import kernels
    from shields.qp import resolve

    auto = resolve("auto")
    env_kernels = "numpy" if kernels.compiled_for(kernels.MIN_ROWS) is None else "compiled"
    ctx = mp.get_context("spawn")
    rows = []
    for n in config.pairs:
        for model in config.models:
            with ctx.Pool(1) as pool:
                row = pool.apply(_measure, ((n, model, config),))
            for setting in PEAK_SETTINGS:
                row[f"peak_mb_{setting}"] = peak_in_fresh_interpreter(n, model, setting, config)
            rows.append(row)
    crowd = []
    for n in config.crowd_pairs:
        for model in config.models:
            with ctx.Pool(1) as pool:
                crowd.append(pool.apply(_measure_crowd, ((n, model, config),)))
    mpe = []
    for n in config.pairs:
        agents = 2 * n
        if agents > config.mpe_agents_max:
            mpe.append({"agents": agents, "mpe_ms": None,
                        "note": f"skipped: O(N^2) Python step, over {config.mpe_agents_max}"})
            continue
        with ctx.Pool(1) as pool:
            mpe.append(pool.apply(_mpe_worker, ((agents, 3 if agents > 50 else 20),)))
    return {"machine": machine(), "config": asdict(config), "rows": rows, "crowd": crowd,
            "mpe": mpe, "derived": derived(rows, mpe, auto, crowd), "auto_backend": auto,
            "env_kernels": env_kernels}


def growth_exponent(pairs: Sequence[int], values: Sequence[float]) -> float:
    """Slope of log(value) against log(N) (1 = linear)."""
    x, y = np.log(np.asarray(pairs, float)), np.log(np.asarray(values, float))
    return float(np.polyfit(x, y, 1)[0])


def derived(rows: Sequence[dict[str, Any]], mpe: Sequence[dict[str, Any]],
            auto: str = "fast", crowd: Sequence[dict[str, Any]] = ()) -> dict[str, Any]:
    """The figures the targets are stated in; ``auto``: what the default backend stands for
    (the speed issue's figures are the default's); ``crowd``: :class:`CrowdRow` s."""
    out: dict[str, Any] = {}
    for c in crowd:
        out[f"crowd_cost_ratio_{c['model']}_N{c['pairs']}"] = c["cost_ratio"]
        out[f"crowd_step_ratio_{c['model']}_N{c['pairs']}"] = c["step_ratio"]
    for r in rows:
        if r["pairs"] not in (10, 1000):
            continue
        compiled = auto == "compiled" and np.isfinite(r["whole_compiled_us_per_agent"])
        tag = f"{r['model']}_N{r['pairs']}"
        out[f"whole_default_us_per_agent_{tag}"] = r[
            "whole_compiled_us_per_agent" if compiled else "whole_shield_us_per_agent"]
        if r["pairs"] == 1000:
            out[f"qp_default_us_per_agent_{tag}"] = r[
                "compiled_us_per_agent" if compiled else "fast_us_per_agent"]
            out[f"env_ms_{tag}"] = r["env_ms"]
    kin = {r["pairs"]: r for r in rows if r["model"] == "kinematic"}
    for model in sorted({r["model"] for r in rows}):
        mine = sorted((r for r in rows if r["model"] == model), key=lambda r: r["pairs"])
        big = [r for r in mine if r["pairs"] >= 10]
        if len(big) >= 2:
            out[f"shield_growth_exponent_{model}"] = growth_exponent(
                [r["pairs"] for r in big], [r["shield_us_per_agent"] * r["agents"] for r in big])
        for r in mine:
            peer = next((m for m in mpe if m["agents"] == r["agents"] and m.get("mpe_ms")), None)
            if peer is not None:
                out[f"env_vs_mpe2_{model}_N{r['pairs']}"] = peer["mpe_ms"] / r["env_ms"]
    if 50 in kin:
        out["fast_vs_cvxpy_N50"] = kin[50]["cvxpy_us_per_agent"] / kin[50]["fast_us_per_agent"]
    if 1000 in kin:
        out["shield_us_per_agent_N1000"] = kin[1000]["shield_us_per_agent"]
        out["whole_shield_us_per_agent_N1000"] = kin[1000]["whole_shield_us_per_agent"]
        if np.isfinite(kin[1000]["compiled_us_per_agent"]):
            out["compiled_us_per_agent_N1000"] = kin[1000]["compiled_us_per_agent"]
            out["whole_compiled_us_per_agent_N1000"] = kin[1000]["whole_compiled_us_per_agent"]
        out["whole_full_us_per_agent_N1000"] = kin[1000]["whole_full_us_per_agent"]
        out["whole_off_us_per_agent_N1000"] = kin[1000]["whole_off_us_per_agent"]
        out["summary_infos_us_per_agent_N1000"] = kin[1000]["summary_infos_us_per_agent"]
        out["peak_mb_N1000"] = max(r["peak_mb"] for r in rows if r["pairs"] == 1000)
        for setting in PEAK_SETTINGS:
            peaks = [r[f"peak_mb_{setting}"] for r in rows if r["pairs"] == 1000]
            if np.isfinite(peaks).all():
                out[f"peak_mb_{setting}_N1000"] = max(peaks)
        if 10 in kin:
            out["per_agent_N1000_vs_N10"] = (kin[1000]["shield_us_per_agent"]
                                             / kin[10]["shield_us_per_agent"])
    if 100 in kin:
        out["shielded_vs_env_N100"] = kin[100]["shielded_ms"] / kin[100]["env_ms"]
    return out


def machine() -> dict[str, Any]:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            names = [line.split(":", 1)[1].strip() for line in fh if line.startswith("model name")]
        cpu = names[0] if names else cpu
    except OSError:
        pass
    import scipy

    return {"cpu": cpu, "cores": mp.cpu_count(), "python": platform.python_version(),
            "numpy": np.__version__, "scipy": scipy.__version__}


_MODELS = ("kinematic", "dynamic")
"""UAV models of the per-model targets (this module imports no env code)."""

TARGETS = (
    ("fast_vs_cvxpy_N50", ">=", 300.0, "fast vs cvxpy per agent-QP, N = 50"),
    ("shield_us_per_agent_N1000", "<=", 3.0, "us per agent-QP incl. Watcher, N = 1000"),
    ("whole_shield_us_per_agent_N1000", "<=", 3.0,
     "whole shield (with - without), fast QP, us per agent, N = 1000"),
    ("whole_compiled_us_per_agent_N1000", "<=", 3.0,
     "whole shield (with - without), compiled QP, us per agent, N = 1000"),
    ("whole_off_us_per_agent_N1000", "<=", 3.0,
     "whole shield, fast QP, no info table, us per agent, N = 1000"),
    ("compiled_us_per_agent_N1000", "<=", 0.3, "compiled QP, us per agent, N = 1000"),
    ("summary_infos_us_per_agent_N1000", "<=", 1.0,
     "the shield's summary infos, us per agent, N = 1000"),
    ("shielded_vs_env_N100", "<=", 2.0, "shielded / unshielded step, N = 100 (kinematic)"),
    ("per_agent_N1000_vs_N10", "<=", 1.5, "shield time per agent, N = 1000 vs N = 10"),
    ("peak_mb_N1000", "<=", 500.0, "peak memory at N = 1000, MB"),
    # the speed issue (25): the default backend's figures, both models
    *((f"whole_default_us_per_agent_{m}_N1000", "<=", 1.0,
       f"whole shield, default backend, us per agent, N = 1000 ({m})") for m in _MODELS),
    *((f"whole_default_us_per_agent_{m}_N10", "<=", 3.0,
       f"whole shield, default backend, us per agent, N = 10 ({m})") for m in _MODELS),
    *((f"qp_default_us_per_agent_{m}_N1000", "<=", 0.3,
       f"the default backend's QP, us per agent, N = 1000 ({m})") for m in _MODELS),
    *((f"env_ms_{m}_N1000", "<=", 4.0, f"the bare env's step, ms, N = 1000 ({m})")
      for m in _MODELS),
    *((f"crowd_cost_ratio_{m}_N1000", "<=", 1.5,
       f"shield per agent, crowd (2.14x dense) / default, N = 1000 ({m})") for m in _MODELS),
    *((f"crowd_step_ratio_{m}_N1000", "<=", 1.5,
       f"shielded step per agent, crowd / default, N = 1000 ({m})") for m in _MODELS),
)


def table(result: dict[str, Any]) -> str:
    """Plain-text report: per-configuration figures, mpe2, derived targets."""
    from aeroground_env.kernels import MIN_ROWS

    head = ("N", "model", "env ms", "shielded ms", "Watcher ms", "fast ms", "fast us/ag",
            "p99", "compiled us/ag", "shield us/ag", "whole us/ag", "whole compiled",
            "whole full", "whole off", "summary infos", "clarabel us/ag",
            "cvxpy us/ag", "ag-steps/s", "shielded ag-steps/s", "peak MB", "MB env",
            "MB fast", "MB compiled")
    lines = ["  ".join(f"{h:>10}" for h in head)]
    for r in result["rows"]:
        vals = (r["pairs"], r["model"], r["env_ms"], r["shielded_ms"], r["watcher_ms"],
                r["fast_ms"], r["fast_us_per_agent"], r["fast_us_per_agent_p99"],
                r["compiled_us_per_agent"], r["shield_us_per_agent"],
                r["whole_shield_us_per_agent"], r["whole_compiled_us_per_agent"],
                r["whole_full_us_per_agent"], r["whole_off_us_per_agent"],
                r["summary_infos_us_per_agent"],
                r["clarabel_us_per_agent"],
                r["cvxpy_us_per_agent"],
                r["agent_steps_per_s"], r["agent_steps_per_s_shielded"], r["peak_mb"],
                r["peak_mb_env"], r["peak_mb_fast"], r["peak_mb_compiled"])
        lines.append("  ".join(f"{v:>10.1f}" if isinstance(v, float) else f"{v:>10}"
                               for v in vals))
    if result.get("crowd"):
        lines.append("")
        lines.append("the crowd (no home jitter, cells of 2 s_g x "
                     f"{CROWD_MARGIN}, 2.5 % above the narrowest the env accepts) against the "
                     "default room, default backend:")
        lines.append("  ".join(f"{h:>12}" for h in (
            "N", "model", "backend", "density x", "us/ag", "us/ag crowd", "cost x",
            "step ms", "step crowd", "step x", "rows/UAV", "rows crowd", "interv.",
            "interv. crowd")))
        for c in result["crowd"]:
            vals = (c["pairs"], c["model"], c["backend"], c["density"], c["whole_us_per_agent"],
                    c["whole_us_per_agent_crowd"], c["cost_ratio"], c["shielded_ms"],
                    c["shielded_ms_crowd"], c["step_ratio"], c["rows_mean_uav"],
                    c["rows_mean_uav_crowd"], c["intervened_share"],
                    c["intervened_share_crowd"])
            lines.append("  ".join(f"{v:>12.2f}" if isinstance(v, float) else f"{v:>12}"
                                   for v in vals))
    lines.append("")
    lines.append("mpe2 simple_spread (continuous), same agent count:")
    for m in result["mpe"]:
        ms = m.get("mpe_ms")
        lines.append(f"  {m['agents']:>5} agents: " + (f"{ms:.2f} ms/step" if ms else m["note"]))
    lines.append("")
    lines.append(f"slow backends: {result['config']['sample']} sampled agents x "
                 f"{result['config']['slow_steps']} steps per configuration, one call per agent")
    lines.append("derived:")
    d = result["derived"]
    for key, op, goal, label in TARGETS:
        if key in d:
            ok = d[key] >= goal if op == ">=" else d[key] <= goal
            lines.append(f"  {label:<52} {d[key]:10.2f}  (target {op} {goal:g}: "
                         f"{'met' if ok else 'NOT met'})")
    for key, value in d.items():
        if key not in {t[0] for t in TARGETS}:
            lines.append(f"  {key:<52} {value:10.2f}")
    if "auto_backend" in result:
        lines.append(f"the default QP backend 'auto' stands for '{result['auto_backend']}' here "
                     f"(the columns name theirs)")
    if "env_kernels" in result:
        lines.append(f"the env's kernels (worlds of >= {MIN_ROWS} agents): "
                     f"{result['env_kernels']} here (aeroground_env.kernels)")
    m = result["machine"]
    lines.append(f"machine: {m['cpu']}, {m['cores']} cores, Python {m['python']}, "
                 f"NumPy {m['numpy']}, SciPy {m['scipy']}")
    return "\n".join(lines)
