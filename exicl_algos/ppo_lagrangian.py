"""PPO-Lagrangian on Stable-Baselines3's PPO (a subclass, not a fork).

The constrained problem ``max_pi J_r(pi)  s.t.  J_c(pi) <= d`` is solved through
its Lagrangian ``min_{lambda >= 0} max_pi J_r - lambda (J_c - d)``:

* per-step costs come from ``info["cost"]`` and are recorded while SB3 collects
  a rollout (a thin callback wrapper, so SB3's loop is used unchanged);
* a separate cost critic V_c gives cost advantages by SB3's own GAE, with the
  same bootstrapping on time-limit truncation that SB3 applies to rewards;
* the policy is updated by PPO's clipped surrogate on the mixed advantage
  ``(A_r - lambda * A_c) / (1 + lambda)``;
* lambda follows projected dual ascent, ``lambda <- max(0, lambda + lr (J_c - d))``,
  where J_c is the mean cost of the episodes finished in the latest rollout.

Logged under ``lagrangian/``: ``lambda``, ``episode_cost``, ``cost_value_loss``.
"""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np
import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.utils import obs_as_tensor
from stable_baselines3.common.vec_env import VecEnv
from torch import nn


class _RecordCosts(BaseCallback):
    """Wraps the caller's callback: forwards every hook, and reads costs on each step."""

    def __init__(self, model: PPOLagrangian, inner: BaseCallback) -> None:
        super().__init__()
        self.agent, self.inner = model, inner

    def update_locals(self, locals_: dict[str, Any]) -> None:
        self._step_locals = locals_
        self.inner.update_locals(locals_)

    def on_rollout_start(self) -> None:
        self.inner.on_rollout_start()

    def on_rollout_end(self) -> None:
        self.inner.on_rollout_end()

    def on_step(self) -> bool:
        self.agent._record_step_costs(
            self._step_locals["n_steps"], self._step_locals["infos"], self._step_locals["dones"]
        )
        return self.inner.on_step()

    def _on_step(self) -> bool:  # required by BaseCallback; on_step is overridden above
        return True


class PPOLagrangian(PPO):
    """PPO with a cost critic and a Lagrange multiplier on the mean episode cost.

    Takes every :class:`~stable_baselines3.PPO` argument, plus:

    :param cost_limit: d, the allowed mean cost per episode.
    :param lambda_init: initial Lagrange multiplier.
    :param lambda_lr: dual ascent step size.
    :param lambda_max: cap on the multiplier (keeps one bad rollout from freezing the policy).
    :param cost_gamma: discount of the cost returns (default: ``gamma``).
    :param cost_critic_lr: Adam learning rate of the cost critic.
    :param cost_critic_hidden: hidden layer sizes of the cost critic MLP.
    """

    def __init__(
        self,
        policy: Any,
        env: Any,
        cost_limit: float = 0.0,
        lambda_init: float = 0.001,
        lambda_lr: float = 0.035,
        lambda_max: float = 100.0,
        cost_gamma: float | None = None,
        cost_critic_lr: float = 1e-3,
        cost_critic_hidden: tuple[int, ...] = (64, 64),
        **ppo_kwargs: Any,
    ) -> None:
        if cost_limit < 0 or lambda_init < 0 or lambda_lr < 0:
            raise ValueError("cost_limit, lambda_init and lambda_lr must be >= 0")
        self.cost_limit = float(cost_limit)
        self.lagrange_multiplier = float(lambda_init)
        self.lambda_lr = float(lambda_lr)
        self.lambda_max = float(lambda_max)
        self.cost_gamma = cost_gamma
        self.cost_critic_lr = cost_critic_lr
        self.cost_critic_hidden = tuple(cost_critic_hidden)
        super().__init__(policy, env, **ppo_kwargs)

    # ----- setup and persistence -------------------------------------------------
    def _setup_model(self) -> None:
        super()._setup_model()
        if self.cost_gamma is None:
            self.cost_gamma = self.gamma
        obs_dim = int(np.prod(self.observation_space.shape))
        layers: list[nn.Module] = []
        for width in self.cost_critic_hidden:
            layers += [nn.Linear(obs_dim, width), nn.Tanh()]
            obs_dim = width
        self.cost_critic = nn.Sequential(*layers, nn.Linear(obs_dim, 1)).to(self.device)
        self.cost_optimizer = th.optim.Adam(self.cost_critic.parameters(), lr=self.cost_critic_lr)
        # SB3's buffer doubles as the cost buffer: "rewards" hold costs, "values" V_c.
        self.cost_buffer = RolloutBuffer(
            self.n_steps,
            self.observation_space,
            self.action_space,
            device=self.device,
            gamma=self.cost_gamma,
            gae_lambda=self.gae_lambda,
            n_envs=self.n_envs,
        )
        self._step_costs = np.zeros((self.n_steps, self.n_envs), dtype=np.float32)
        self._running_episode_cost = np.zeros(self.n_envs)
        self._finished_episode_costs: list[float] = []
        self.episode_cost_history: deque[float] = deque(maxlen=100)

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts, tensors = super()._get_torch_save_params()
        return [*state_dicts, "cost_critic", "cost_optimizer"], tensors

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "cost_critic", "cost_optimizer", "cost_buffer"]

    # ----- rollout ---------------------------------------------------------------
    def cost_value(self, obs: np.ndarray | th.Tensor) -> th.Tensor:
        """V_c of (already preprocessed / normalised) observations, shape (N,)."""
        if not isinstance(obs, th.Tensor):
            obs = obs_as_tensor(np.asarray(obs, dtype=np.float32), self.device)
        return self.cost_critic(obs.float().reshape(obs.shape[0], -1)).squeeze(-1)

    def _record_step_costs(self, step: int, infos: list[dict], dones: np.ndarray) -> None:
        for env_idx, info in enumerate(infos):
            if "cost" not in info:
                raise KeyError("PPOLagrangian needs info['cost'] from every env step")
            cost = float(info["cost"])
            self._running_episode_cost[env_idx] += cost
            if dones[env_idx]:
                self._finished_episode_costs.append(self._running_episode_cost[env_idx])
                self._running_episode_cost[env_idx] = 0.0
                terminal = info.get("terminal_observation")
                if terminal is not None and info.get("TimeLimit.truncated", False):
                    with th.no_grad():
                        cost += self.cost_gamma * float(self.cost_value(terminal[None])[0])
            self._step_costs[step, env_idx] = cost

    def collect_rollouts(
        self, env: VecEnv, callback: BaseCallback, rollout_buffer: RolloutBuffer, n_rollout_steps: int
    ) -> bool:
        self._step_costs[:] = 0.0
        self._finished_episode_costs = []
        if not super().collect_rollouts(env, _RecordCosts(self, callback), rollout_buffer, n_rollout_steps):
            return False
        # Cost GAE with SB3's own routine, on the observations PPO just stored.
        obs = rollout_buffer.observations.reshape(self.n_steps * self.n_envs, -1)
        with th.no_grad():
            values = self.cost_value(obs).cpu().numpy().reshape(self.n_steps, self.n_envs)
            last_values = self.cost_value(self._last_obs)
        cb = self.cost_buffer
        cb.reset()
        cb.rewards[:] = self._step_costs
        cb.values[:] = values
        cb.episode_starts[:] = rollout_buffer.episode_starts
        cb.full = True
        cb.compute_returns_and_advantage(last_values=last_values, dones=self._last_episode_starts)
        self.episode_cost_history.extend(self._finished_episode_costs)
        return True

    # ----- update ----------------------------------------------------------------
    def _mean_episode_cost(self) -> float | None:
        if self._finished_episode_costs:
            return float(np.mean(self._finished_episode_costs))
        if self.episode_cost_history:  # long episodes: no episode ended in this rollout
            return float(np.mean(self.episode_cost_history))
        return None

    def train(self) -> None:
        episode_cost = self._mean_episode_cost()
        if episode_cost is not None:
            step = self.lambda_lr * (episode_cost - self.cost_limit)
            self.lagrange_multiplier = float(np.clip(self.lagrange_multiplier + step, 0.0, self.lambda_max))
            self.logger.record("lagrangian/episode_cost", episode_cost)
        lam = self.lagrange_multiplier
        reward_adv = self.rollout_buffer.advantages
        self.rollout_buffer.advantages = (reward_adv - lam * self.cost_buffer.advantages) / (1.0 + lam)
        obs = th.as_tensor(self.rollout_buffer.observations.reshape(self.n_steps * self.n_envs, -1)).to(self.device)
        super().train()
        self.logger.record("lagrangian/lambda", lam)
        self.logger.record("lagrangian/cost_value_loss", self._train_cost_critic(obs))

    def _train_cost_critic(self, obs: th.Tensor) -> float:
        returns = th.as_tensor(self.cost_buffer.returns.reshape(-1), dtype=th.float32).to(self.device)
        n, losses = returns.shape[0], []
        for _ in range(self.n_epochs):
            for idx in th.randperm(n, device=self.device).split(self.batch_size):
                loss = nn.functional.mse_loss(self.cost_value(obs[idx]), returns[idx])
                self.cost_optimizer.zero_grad()
                loss.backward()
                self.cost_optimizer.step()
                losses.append(loss.item())
        return float(np.mean(losses))
