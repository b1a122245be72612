"""The evaluation policy of ExICL: the diffusion planner guided by a chosen constraint.

Closed loop, batched over many episodes: every ``replan_every`` env steps the
planner samples one guided plan per active episode from its current state
(in-painted as the plan's first state) and then plays the plan's actions in
order until the next replanning.
"""

from __future__ import annotations

import numpy as np
import torch

from exicl_algos.exicl.diffusion import GaussianDiffusion, Normalizer
from exicl_algos.exicl.verifier import CostValue, RewardValue, VerifierConfig, generate_plans


class DiffusionPlanner:
    """Batched policy ``(N, obs_dim) -> (N, act_dim)`` over raw observations and actions.

    :param replan_every: env steps between plans (<= horizon).
    :param cost: the constraint to respect (None: plan without one).
    :param lagrange_multiplier: weight of its cost value in the guide.
    """

    def __init__(
        self,
        diffusion: GaussianDiffusion,
        normalizer: Normalizer,
        verifier_config: VerifierConfig,
        cost: CostValue | None = None,
        lagrange_multiplier: float = 1.0,
        reward: RewardValue | None = None,
        replan_every: int = 8,
        seed: int = 0,
    ) -> None:
        if not 1 <= replan_every <= diffusion.horizon:
            raise ValueError(f"replan_every must be in [1, horizon={diffusion.horizon}], got {replan_every}")
        self.diffusion, self.normalizer, self.config = diffusion, normalizer, verifier_config
        self.cost, self.lagrange_multiplier, self.reward = cost, lagrange_multiplier, reward
        self.replan_every = replan_every
        self.obs_dim = diffusion.observation_dim
        self.generator = torch.Generator().manual_seed(seed)
        self._plans: np.ndarray | None = None  # (N, H, D) raw
        self._age = np.zeros(0, dtype=int)  # steps played from each row's plan

    def reset(self, n: int) -> None:
        """Start ``n`` fresh episodes (forget every plan)."""
        self._plans = None
        self._age = np.full(n, self.replan_every, dtype=int)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        obs = np.atleast_2d(np.asarray(obs, dtype=np.float64))
        n = obs.shape[0]
        if self._age.shape[0] != n:
            self.reset(n)
        stale = np.flatnonzero(self._age >= self.replan_every)
        if stale.size:
            padded = np.concatenate([obs[stale], np.zeros((stale.size, self.diffusion.transition_dim - self.obs_dim))], 1)
            start = torch.as_tensor(self.normalizer.normalize(padded)[:, : self.obs_dim], dtype=torch.float32)
            plans = generate_plans(
                self.diffusion, start, self.cost, self.lagrange_multiplier, self.config, self.reward, self.generator
            )
            raw = self.normalizer.unnormalize(plans.numpy().astype(np.float64))
            if self._plans is None:
                self._plans = np.zeros((n, *raw.shape[1:]))
            self._plans[stale] = raw
            self._age[stale] = 0
        actions = self._plans[np.arange(n), self._age, self.obs_dim :]
        self._age += 1
        return actions

    def restart(self, rows: np.ndarray) -> None:
        """Force replanning for ``rows`` (episodes that were reset)."""
        self._age[rows] = self.replan_every
