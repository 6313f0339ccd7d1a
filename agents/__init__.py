"""Policies with one interface: ``actions = policy.act(observations)``.

``PPOPolicy`` (stable-baselines3, torch) is imported on first use, so that ``import agents`` stays
light and works without the ``rl`` extras.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from agents.base import Policy
from agents.baselines import AdversarialPolicy, RandomPolicy
from agents.nominal import NominalGains, NominalPolicy

if TYPE_CHECKING:
    from agents.learned import PPOPolicy

__all__ = [
    "AdversarialPolicy",
    "NominalGains",
    "NominalPolicy",
    "PPOPolicy",
    "Policy",
    "RandomPolicy",
]


def __getattr__(name: str) -> Any:
    if name == "PPOPolicy":
        from agents.learned import PPOPolicy

        return PPOPolicy
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)
