"""Policies with one interface: ``actions = policy.act(observations)``."""

from agents.base import Policy
from agents.baselines import AdversarialPolicy, RandomPolicy
from agents.nominal import NominalGains, NominalPolicy

__all__ = ["AdversarialPolicy", "NominalGains", "NominalPolicy", "Policy", "RandomPolicy"]
