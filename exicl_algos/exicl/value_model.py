"""Reward value model V_r(tau^i, i): the return-to-go of a noised trajectory window.

Trained on windows noised to a random diffusion step (as Diffuser does: the
guide is evaluated on noisy intermediate plans), to predict the discounted
return from the window's first step *to the end of the episode* (gamma 0.99).
With sparse rewards a window-only return is zero almost everywhere; the
return to the episode's end is what tells plans that head for the goal apart
(docs/exicl.md).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch
from torch import nn

from exicl_algos.exicl.activations import Mish
from exicl_algos.exicl.diffusion import SinusoidalStepEmbedding, down_path


def discounted_returns_to_go(rewards: np.ndarray, gamma: float) -> np.ndarray:
    """G_t = sum_{k >= t} gamma^(k - t) r_k for one episode's rewards (T,) -> (T,)."""
    rewards = np.asarray(rewards, dtype=np.float64)
    out = np.zeros_like(rewards)
    running = 0.0
    for t in range(len(rewards) - 1, -1, -1):
        running = rewards[t] + gamma * running
        out[t] = running
    return out


def window_returns(episode_rewards: list[np.ndarray], starts: np.ndarray, gamma: float) -> np.ndarray:
    """Return-to-go at each window start; ``starts`` (N, 2) = (episode, t) as from make_windows."""
    per_episode = [discounted_returns_to_go(r, gamma) for r in episode_rewards]
    return np.array([per_episode[e][t] for e, t in starts], dtype=np.float32)


class ValueModel(nn.Module):
    """Temporal conv encoder (the U-Net's down path) + MLP head -> one value per window.

    :param transition_dim: size of x_t = (s_t, a_t).
    :param horizon: window length (a multiple of 2**(len(multipliers) - 1)).
    :param width: channels of the first level.
    :param multipliers: channel multiplier per level.
    :param step_embed_dim: size of the diffusion-step embedding.
    """

    def __init__(
        self,
        transition_dim: int,
        horizon: int,
        width: int = 32,
        multipliers: Sequence[int] = (1, 2, 4, 8),
        step_embed_dim: int = 32,
    ) -> None:
        super().__init__()
        factor = 2 ** (len(multipliers) - 1)
        if horizon % factor:
            raise ValueError(f"horizon {horizon} must be a multiple of {factor}")
        self.transition_dim, self.horizon = transition_dim, horizon
        step_features = 4 * step_embed_dim
        self.step_mlp = nn.Sequential(
            SinusoidalStepEmbedding(step_embed_dim), nn.Linear(step_embed_dim, step_features), Mish()
        )
        channels = [width * m for m in multipliers]
        self.blocks, self.downsamples = down_path(transition_dim, channels, step_features)
        in_channels = channels[-1]
        flat = in_channels * (horizon // factor)
        self.head = nn.Sequential(
            nn.Linear(flat + step_features, 256), Mish(), nn.Linear(256, 64), Mish(), nn.Linear(64, 1)
        )

    def forward(self, x: torch.Tensor, steps: torch.Tensor) -> torch.Tensor:
        """V_r for windows ``x`` (B, H, D) at diffusion steps (B,): shape (B,)."""
        if x.dim() != 3 or x.shape[1:] != (self.horizon, self.transition_dim):
            raise ValueError(f"expected (batch, {self.horizon}, {self.transition_dim}), got {tuple(x.shape)}")
        t = self.step_mlp(steps.reshape(-1))
        h = x.transpose(1, 2)
        for (first, second), down in zip(self.blocks, self.downsamples):
            h = down(second(first(h, t), t))
        return self.head(torch.cat([h.flatten(1), t], dim=-1)).squeeze(-1)


def value_loss(
    model: ValueModel,
    diffusion_q_sample,
    n_steps: int,
    windows: torch.Tensor,
    targets: torch.Tensor,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """MSE of V_r on windows noised to uniformly drawn steps (``diffusion_q_sample(x0, i, noise)``).

    Steps and noise come from ``generator`` so that training (and a resumed training)
    leaves the global RNG alone.
    """
    steps = torch.randint(0, n_steps, (windows.shape[0],), device=windows.device, generator=generator)
    noise = torch.randn(windows.shape, device=windows.device, dtype=windows.dtype, generator=generator)
    return nn.functional.mse_loss(model(diffusion_q_sample(windows, steps, noise), steps), targets)
