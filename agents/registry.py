"""Policies by name: what the command line's ``--policy`` accepts."""

from __future__ import annotations

from pathlib import Path

from agents.base import Policy
from agents.baselines import AdversarialPolicy, RandomPolicy
from agents.nominal import NominalGains, NominalPolicy

BUILTIN: tuple[str, ...] = ("nominal", "random", "adversarial", "ppo")
RLLIB_PREFIX = "rllib:"
"""``rllib:PATH``: an RLlib checkpoint directory (``aeroground train --engine rllib``)."""
NOMINAL_PREFIX = "nominal:"
"""``nominal:NAME=VALUE:...``: the nominal controller with other gains
(:meth:`agents.nominal.NominalGains.parse`, e.g. ``nominal:clearance=0.4``)."""
BENCHMARL_PREFIX = "benchmarl:"
"""``benchmarl:PATH``: a BenchMARL policy directory (``aeroground train --engine benchmarl``)."""
SHIPPED_CHECKPOINTS: dict[str, Path] = {
    model: Path(__file__).parent / "checkpoints" / f"ppo_{model}.zip"
    for model in ("dynamic", "kinematic")}
"""The small PPO policies that ship with the package, one per UAV model (each JSON sidecar
has its command and figures); ``ppo`` is the one of the env's model."""
SHIPPED_CHECKPOINT = SHIPPED_CHECKPOINTS["dynamic"]
"""The shipped policy of the paper's UAV model (the quadrotor)."""


def shipped_checkpoint(env: object) -> Path:
    """The shipped checkpoint for ``env``'s UAV model (``env.unwrapped.config.uav_model``; the
    quadrotor's for an env without one)."""
    config = getattr(getattr(env, "unwrapped", env), "config", None)
    return SHIPPED_CHECKPOINTS.get(getattr(config, "uav_model", "dynamic"), SHIPPED_CHECKPOINT)


def make_policy(spec: str, env: object, seed: int | None = None) -> Policy:
    """``nominal``, ``nominal:NAME=VALUE:...`` (other gains, :data:`NOMINAL_PREFIX`), ``random``,
    ``adversarial``, ``ppo`` (the shipped checkpoint of the env's UAV model,
    :func:`shipped_checkpoint`), the path of a
    PPO checkpoint ``.zip`` saved by ``aeroground train``, ``rllib:PATH``, a checkpoint
    directory of ``aeroground train --engine rllib`` (:class:`agents.rllib_policy.RLlibPolicy`),
    or ``benchmarl:PATH``, the output of ``aeroground train --engine benchmarl``
    (:class:`agents.benchmarl_policy.BenchmarlPolicy`, for the N it was trained on).

    Raises ValueError for an unknown name and FileNotFoundError for a missing checkpoint.
    """
    if spec == "nominal":
        return NominalPolicy(env)
    if spec.startswith(NOMINAL_PREFIX):
        return NominalPolicy(env, NominalGains.parse(spec[len(NOMINAL_PREFIX):]))
    if spec == "random":
        return RandomPolicy(env, seed=seed)
    if spec == "adversarial":
        return AdversarialPolicy(env)
    if spec == "ppo" or spec.endswith(".zip"):
        path = shipped_checkpoint(env) if spec == "ppo" else Path(spec)
        if not path.is_file():
            raise FileNotFoundError(f"no PPO checkpoint at {path}")
        from agents.learned import PPOPolicy

        return PPOPolicy.load(path)
    if spec.startswith(RLLIB_PREFIX):
        from agents.rllib_policy import RLlibPolicy

        return RLlibPolicy.load(spec[len(RLLIB_PREFIX):], env)
    if spec.startswith(BENCHMARL_PREFIX):
        from agents.benchmarl_policy import BenchmarlPolicy

        return BenchmarlPolicy.load(spec[len(BENCHMARL_PREFIX):], env)
    raise ValueError(f"unknown policy {spec!r}: use one of {BUILTIN}, {NOMINAL_PREFIX}GAINS, "
                     f"a checkpoint path (.zip), {RLLIB_PREFIX}PATH or {BENCHMARL_PREFIX}PATH")
