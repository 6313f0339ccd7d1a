"""Reference policies for tests, stress runs and benchmarks: random and adversarial."""

from __future__ import annotations

import numpy as np

from aeroground_env.observations import LAYOUT
from agents.base import Array, MatrixPolicy


class RandomPolicy(MatrixPolicy):
    """Uniform random normalized velocity commands in [-1, 1] (seeded via ``reset(seed)``)."""

    def __init__(self, env: object | None = None, seed: int | None = None) -> None:
        self.rng = np.random.default_rng(seed)

    def reset(self, seed: int | None = None) -> None:
        if seed is not None:
            self.rng = np.random.default_rng(seed)

    def act_matrix(self, obs: Array) -> Array:
        return self.rng.uniform(-1.0, 1.0, (len(obs), 3))


class AdversarialPolicy(MatrixPolicy):
    """Drives every agent at full speed at its nearest neighbour, or at the nearest wall when no
    neighbour is in view: the worst case a safety filter should face.

    The neighbours are the K observed others; ``include_partner`` adds the agent's own pair
    partner (a UAV then dives at its own UGV). A UGV aims its offset point at the target's
    horizontal position. Deterministic.
    """

    def __init__(self, env: object | None = None, include_partner: bool = False) -> None:
        """``env`` is accepted for the common policy signature and not used."""
        self.include_partner = include_partner

    def act_matrix(self, obs: Array) -> Array:
        """Full-speed actions (n, 3) towards the nearest other body."""
        is_uav = obs[:, LAYOUT.is_uav] > 0.5
        partner = (obs[:, LAYOUT.partner_rel_pos] if self.include_partner
                   else np.full((len(obs), 3), np.inf))
        blocks, nb = LAYOUT.neighbours(obs), LAYOUT.neighbour
        present = blocks[:, :, nb.present] > 0.5
        others = np.where(present[..., None], blocks[:, :, nb.rel_pos], np.inf)
        rel = np.concatenate([partner[:, None], others], axis=1)  # (n, K+1, 3)
        rel[~is_uav, :, 2] = 0.0
        dist = np.linalg.norm(np.where(np.isfinite(rel), rel, 1e9), axis=2)
        best = np.take_along_axis(rel, dist.argmin(axis=1)[:, None, None], axis=1)[:, 0]
        best = np.where(np.isfinite(best), best, 0.0)
        # the nearest wall: smallest box distance, pushed towards it
        box = obs[:, LAYOUT.box_dist].copy()
        box[~is_uav, 4] = np.inf
        wall = box.argmin(axis=1)
        wall_dir = np.zeros((len(obs), 3))
        axis, sign = np.array([0, 0, 1, 1, 2])[wall], np.array([-1, 1, -1, 1, 1])[wall]
        wall_dir[np.arange(len(obs)), axis] = sign
        norm = np.linalg.norm(best, axis=1, keepdims=True)
        to_wall = norm[:, 0] < 1e-9
        direction = np.where(to_wall[:, None], wall_dir, best / np.maximum(norm, 1e-12))
        scale = np.max(np.abs(direction), axis=1, keepdims=True)
        return direction / np.maximum(scale, 1e-12)
