"""The evaluation policy of ExICL: the diffusion planner guided by a chosen constraint.

Closed loop, batched over many episodes: every ``replan_every`` env steps the
planner samples ``candidates`` guided plans per active episode from its current
state (in-painted as the plan's first state), keeps the one with the highest
clean-state value V_r - lambda V_c (Diffuser's "pick the best sample"), and
follows it until the next replanning. Guidance alone only tilts the samples
toward the objective; the selection makes the constraint bind whenever any
of the candidates respects it.

Following a plan: with an inverse dynamics model (``exicl.inverse_dynamics``)
each action is ``g(current state, planned state k steps ahead)`` (k = the
model's ``lookahead``), so the ball tracks
the planned states even when the plan's own actions would not realise them;
without one, the plan's actions are played open loop.
"""

from __future__ import annotations

import numpy as np
import torch

from exicl_algos.exicl.diffusion import GaussianDiffusion, Normalizer
from exicl_algos.exicl.inverse_dynamics import InverseDynamics
from exicl_algos.exicl.verifier import CostValue, RewardValue, VerifierConfig, generate_plans


class DiffusionPlanner:
    """Batched policy ``(N, obs_dim) -> (N, act_dim)`` over raw observations and actions.

    :param replan_every: env steps between plans (<= horizon).
    :param cost: the constraint to respect (None: plan without one).
    :param lagrange_multiplier: weight of its cost value in the guide.
    :param candidates: plans sampled per replanning; the best one is played.
    :param inverse_dynamics: track the planned states with ``a = g(s, s'_plan)`` (None: play the plan's actions).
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
        candidates: int = 1,
        inverse_dynamics: InverseDynamics | None = None,
    ) -> None:
        if not 1 <= replan_every <= diffusion.horizon:
            raise ValueError(f"replan_every must be in [1, horizon={diffusion.horizon}], got {replan_every}")
        self.diffusion, self.normalizer, self.config = diffusion, normalizer, verifier_config
        self.cost, self.lagrange_multiplier, self.reward = cost, lagrange_multiplier, reward
        if candidates < 1:
            raise ValueError(f"candidates must be >= 1, got {candidates}")
        self.replan_every, self.candidates = replan_every, candidates
        self.inverse_dynamics = inverse_dynamics
        self.obs_dim = diffusion.observation_dim
        self.generator = torch.Generator().manual_seed(seed)
        self._plans: np.ndarray | None = None  # (N, H, D) raw
        self._age = np.zeros(0, dtype=int)  # steps played from each row's plan
        self._active = np.zeros(0, dtype=bool)  # rows whose episode still runs (finished rows are not replanned)

    def reset(self, n: int) -> None:
        """Start ``n`` fresh episodes (forget every plan)."""
        self._plans = None
        self._age = np.full(n, self.replan_every, dtype=int)
        self._active = np.ones(n, dtype=bool)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        obs = np.atleast_2d(np.asarray(obs, dtype=np.float64))
        n = obs.shape[0]
        if self._age.shape[0] != n:
            self.reset(n)
        stale = np.flatnonzero((self._age >= self.replan_every) & self._active)
        if stale.size:
            padded = np.concatenate([obs[stale], np.zeros((stale.size, self.diffusion.transition_dim - self.obs_dim))], 1)
            start = torch.as_tensor(self.normalizer.normalize(padded)[:, : self.obs_dim], dtype=torch.float32)
            plans = self._best_plans(start)
            raw = self.normalizer.unnormalize(plans.numpy().astype(np.float64))
            if self._plans is None:
                self._plans = np.zeros((n, *raw.shape[1:]))
            self._plans[stale] = raw
            self._age[stale] = 0
        rows = np.arange(n)
        step = np.minimum(self._age, self.diffusion.horizon - 1)  # finished rows stop ageing at any step
        if self.inverse_dynamics is None:
            actions = self._plans[rows, step, self.obs_dim :]
        else:
            aim = np.minimum(step + self.inverse_dynamics.lookahead, self.diffusion.horizon - 1)
            actions = self._track(obs, self._plans[rows, aim])
        self._age[self._active] += 1
        return actions

    def _track(self, obs: np.ndarray, targets: np.ndarray) -> np.ndarray:
        """Actions g(s, s_target) in raw units; ``targets`` are raw planned transitions (N, D)."""
        pad = np.zeros((len(obs), self.diffusion.transition_dim - self.obs_dim))
        state = self.normalizer.normalize(np.concatenate([obs, pad], 1))[:, : self.obs_dim]
        target = self.normalizer.normalize(targets)[:, : self.obs_dim]
        with torch.no_grad():
            action = self.inverse_dynamics(
                torch.as_tensor(state, dtype=torch.float32), torch.as_tensor(target, dtype=torch.float32)
            ).numpy()
        full = np.concatenate([np.zeros((len(obs), self.obs_dim)), action.astype(np.float64)], 1)
        return self.normalizer.unnormalize(full)[:, self.obs_dim :]

    def _best_plans(self, start: torch.Tensor) -> torch.Tensor:
        return generate_plans(
            self.diffusion, start, self.cost, self.lagrange_multiplier, self.config, self.reward, self.generator,
            candidates=self.candidates,
        )

    def restart(self, rows: np.ndarray) -> None:
        """Force replanning for ``rows`` (episodes that were reset)."""
        self._age[rows] = self.replan_every
        self._active[rows] = True

    def finish(self, rows: np.ndarray) -> None:
        """Stop planning for ``rows`` (episodes that ended for good); their actions are then stale placeholders."""
        self._active[rows] = False
