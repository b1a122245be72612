"""Trajectory diffusion: a Diffuser-style planner (Janner et al., 2022), written from scratch.

A trajectory window of ``horizon`` consecutive transitions ``x_t = concat(s_t, a_t)``
is one sample ``x`` of shape ``(horizon, transition_dim)``. A temporal U-Net is
trained to denoise such windows (DDPM, cosine schedule, the network predicts the
clean window ``x0``), and plans are drawn by ancestral sampling:

* the first state is *in-painted*: ``x[:, 0, :observation_dim] = s_0`` is written
  into the noisy sample after every step, so every plan starts where the agent is;
* an optional *guide* (a differentiable per-sample value, e.g. a learned return
  or a constraint score) nudges each reverse step along its gradient, scaled by the
  posterior variance (classifier guidance, as in Diffuser).

Everything here works in *normalised* space; :class:`Normalizer` maps raw
transitions in and out. Only torch, numpy and the standard library are used.

    config = DiffusionConfig.quick()
    windows, starts = make_windows(obs_list, act_list, config.horizon)   # (N, H, obs_dim + act_dim)
    normalizer = Normalizer().fit(windows.reshape(-1, windows.shape[-1]))
    diffusion = build_diffusion(config, obs_dim, act_dim)
    x0 = torch.as_tensor(normalizer.normalize(windows[batch_indices]))
    loss = diffusion.loss(x0, x0[:, 0, :obs_dim])                      # backward + optimiser step
    s0 = normalizer.normalize(np.concatenate([state, np.zeros(act_dim)]))[:obs_dim]
    plans = normalizer.unnormalize(diffusion.sample(torch.as_tensor(s0, dtype=torch.float32)[None]))
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np
import torch
from torch import nn

from exicl_algos.exicl.activations import Mish

ArrayOrTensor = TypeVar("ArrayOrTensor", np.ndarray, torch.Tensor)
# A guide maps (x: (batch, horizon, transition_dim), step: (batch,) long) to a value (batch,) to maximise.
Guide = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


# ----------------------------------------------------------------------------- normalisation


class Normalizer:
    """Per-dimension mean/std normalisation of transition vectors ``x_t = concat(s_t, a_t)``.

    ``normalize(x) = (x - mean) / std`` with ``std`` floored at ``min_std`` (1e-6), so a
    constant dimension maps to 0 instead of dividing by zero. Mean/std (rather than
    Diffuser's min-max to [-1, 1]) is used because it is robust to a few extreme
    transitions and the diffusion prior N(0, I) then matches the data's scale.
    Works on numpy arrays and torch tensors of shape ``(..., D)``, returning the
    same kind (a tensor keeps its device and dtype).
    """

    def __init__(self, min_std: float = 1e-6) -> None:
        self.min_std = float(min_std)  # floor on the stored std
        self.mean: np.ndarray | None = None  # (D,) float64, set by fit / load_state_dict
        self.std: np.ndarray | None = None  # (D,) float64, already floored

    @property
    def dim(self) -> int:
        """Number of dimensions D the normaliser was fitted on."""
        self._check_fitted()
        assert self.mean is not None
        return int(self.mean.shape[0])

    def fit(self, data: np.ndarray | torch.Tensor) -> Normalizer:
        """Store the per-dimension mean and std of ``data`` of shape ``(N, D)`` (or ``(..., D)``)."""
        array = _to_numpy(data).astype(np.float64)
        if array.ndim < 2 or array.shape[0] == 0:
            raise ValueError(f"Normalizer.fit expects a non-empty (N, D) array, got shape {array.shape}")
        if not np.all(np.isfinite(array)):
            raise ValueError("Normalizer.fit: data contains NaN or infinite values")
        flat = array.reshape(-1, array.shape[-1])
        self.mean = flat.mean(axis=0)
        self.std = np.maximum(flat.std(axis=0), self.min_std)
        return self

    def normalize(self, x: ArrayOrTensor) -> ArrayOrTensor:
        """Map raw transitions to normalised space: ``(x - mean) / std``."""
        mean, std = self._stats_like(x, "normalize")
        return (x - mean) / std

    def unnormalize(self, x: ArrayOrTensor) -> ArrayOrTensor:
        """Map normalised transitions back to raw space: ``x * std + mean``."""
        mean, std = self._stats_like(x, "unnormalize")
        return x * std + mean

    def state_dict(self) -> dict[str, Any]:
        """JSON-serialisable state: plain lists and floats."""
        self._check_fitted()
        assert self.mean is not None and self.std is not None
        return {
            "kind": "mean_std",
            "min_std": self.min_std,
            "mean": [float(v) for v in self.mean],
            "std": [float(v) for v in self.std],
        }

    def load_state_dict(self, state: dict[str, Any]) -> Normalizer:
        """Restore from :meth:`state_dict`'s output."""
        if state.get("kind", "mean_std") != "mean_std":
            raise ValueError(f"Normalizer.load_state_dict: unknown kind {state.get('kind')!r}")
        mean = np.asarray(state["mean"], dtype=np.float64)
        std = np.asarray(state["std"], dtype=np.float64)
        if mean.ndim != 1 or mean.shape != std.shape:
            raise ValueError(f"Normalizer.load_state_dict: mean {mean.shape} and std {std.shape} must be equal 1-D")
        if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(std))):
            raise ValueError("Normalizer.load_state_dict: mean/std contain NaN or infinite values")
        self.min_std = float(state.get("min_std", self.min_std))
        self.mean, self.std = mean, np.maximum(std, self.min_std)
        return self

    def _check_fitted(self) -> None:
        if self.mean is None or self.std is None:
            raise RuntimeError("Normalizer is not fitted: call fit() or load_state_dict() first")

    def _stats_like(self, x: np.ndarray | torch.Tensor, name: str) -> tuple[Any, Any]:
        """Validate ``x`` and return mean/std as the same kind of object (array or tensor)."""
        self._check_fitted()
        assert self.mean is not None and self.std is not None
        if tuple(x.shape[-1:]) != (self.dim,):
            raise ValueError(f"Normalizer.{name}: last dimension is {tuple(x.shape[-1:])}, expected ({self.dim},)")
        if isinstance(x, torch.Tensor):
            if not bool(torch.isfinite(x).all()):
                raise ValueError(f"Normalizer.{name}: input contains NaN or infinite values")
            dtype = x.dtype if x.is_floating_point() else torch.float32
            return (
                torch.as_tensor(self.mean, dtype=dtype, device=x.device),
                torch.as_tensor(self.std, dtype=dtype, device=x.device),
            )
        if not np.all(np.isfinite(x)):
            raise ValueError(f"Normalizer.{name}: input contains NaN or infinite values")
        dtype = x.dtype if np.issubdtype(x.dtype, np.floating) else np.float64
        return self.mean.astype(dtype), self.std.astype(dtype)


def _to_numpy(data: np.ndarray | torch.Tensor) -> np.ndarray:
    if isinstance(data, torch.Tensor):
        return data.detach().cpu().numpy()
    return np.asarray(data)


# ----------------------------------------------------------------------------- noise schedule


def cosine_beta_schedule(steps: int, s: float = 0.008) -> torch.Tensor:
    """Cosine noise schedule (Nichol & Dhariwal, 2021): ``steps`` betas, clipped to [0, 0.999].

    ``alpha_bar(t) = cos^2(((t / steps) + s) / (1 + s) * pi / 2)`` normalised so that
    ``alpha_bar(0) = 1``; ``beta_t = 1 - alpha_bar(t + 1) / alpha_bar(t)``. Computed in
    float64, returned as float32 of shape ``(steps,)``.
    """
    if steps < 1:
        raise ValueError(f"cosine_beta_schedule needs steps >= 1, got {steps}")
    t = torch.linspace(0, steps, steps + 1, dtype=torch.float64)
    alpha_bar = torch.cos(((t / steps) + s) / (1 + s) * math.pi * 0.5) ** 2
    alpha_bar = alpha_bar / alpha_bar[0]
    betas = 1 - (alpha_bar[1:] / alpha_bar[:-1])
    return betas.clamp(0.0, 0.999).to(torch.float32)


# ----------------------------------------------------------------------------- temporal U-Net


class SinusoidalStepEmbedding(nn.Module):
    """Transformer-style sinusoidal embedding of the diffusion step: ``(batch,) -> (batch, dim)``."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        if dim < 4 or dim % 2:
            raise ValueError(f"SinusoidalStepEmbedding needs an even dim >= 4, got {dim}")
        self.dim = dim

    def forward(self, step: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        scale = math.log(10_000) / (half - 1)
        frequencies = torch.exp(-scale * torch.arange(half, device=step.device, dtype=torch.float32))
        angles = step.to(torch.float32)[:, None] * frequencies[None, :]
        return torch.cat([angles.sin(), angles.cos()], dim=-1)


def _group_count(channels: int, max_groups: int = 8) -> int:
    """GroupNorm groups: the largest divisor of ``channels`` not above ``max_groups``.

    This is ``min(8, channels)`` for every power-of-two width (8, 16, 32, ...), and
    still valid for odd widths such as 12 (-> 6 groups).
    """
    for groups in range(min(max_groups, channels), 0, -1):
        if channels % groups == 0:
            return groups
    return 1


class ConvBlock(nn.Module):
    """Conv1d (kernel 5, same padding) -> GroupNorm -> Mish, on ``(batch, channels, horizon)``."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int = 5) -> None:
        super().__init__()
        self.conv = nn.Conv1d(in_channels, out_channels, kernel_size, padding=kernel_size // 2)
        self.norm = nn.GroupNorm(_group_count(out_channels), out_channels)
        self.activation = Mish()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.activation(self.norm(self.conv(x)))


class ResidualTemporalBlock(nn.Module):
    """Two :class:`ConvBlock` s with the step embedding added after the first; residual connection.

    The residual path is a 1x1 conv when the channel count changes, identity otherwise.
    """

    def __init__(self, in_channels: int, out_channels: int, step_feature_dim: int, kernel_size: int = 5) -> None:
        super().__init__()
        self.first = ConvBlock(in_channels, out_channels, kernel_size)
        self.second = ConvBlock(out_channels, out_channels, kernel_size)
        self.step_projection = nn.Linear(step_feature_dim, out_channels)
        self.residual = (
            nn.Conv1d(in_channels, out_channels, 1) if in_channels != out_channels else nn.Identity()
        )

    def forward(self, x: torch.Tensor, step_features: torch.Tensor) -> torch.Tensor:
        h = self.first(x) + self.step_projection(step_features)[:, :, None]
        return self.second(h) + self.residual(x)


def down_path(
    transition_dim: int, channels: Sequence[int], step_feature_dim: int
) -> tuple[nn.ModuleList, nn.ModuleList]:
    """The U-Net's encoder: per level two residual blocks, then a stride-2 conv (none after the last).

    Shared by :class:`TemporalUnet` and the reward value model.
    """
    levels, downsamples = nn.ModuleList(), nn.ModuleList()
    in_channels = transition_dim
    for level, out_channels in enumerate(channels):
        levels.append(
            nn.ModuleList(
                [
                    ResidualTemporalBlock(in_channels, out_channels, step_feature_dim),
                    ResidualTemporalBlock(out_channels, out_channels, step_feature_dim),
                ]
            )
        )
        last = level == len(channels) - 1
        downsamples.append(nn.Identity() if last else nn.Conv1d(out_channels, out_channels, 3, stride=2, padding=1))
        in_channels = out_channels
    return levels, downsamples


class TemporalUnet(nn.Module):
    """1-D U-Net over the time axis of a trajectory window.

    Input and output are ``(batch, horizon, transition_dim)``; internally the time axis
    is the conv length and transition dims are channels. Level ``k`` has
    ``width * multipliers[k]`` channels and two residual blocks; between levels the
    time axis is halved (Conv1d, stride 2) on the way down and doubled
    (ConvTranspose1d) on the way up; every down level's output is concatenated onto
    the up path at the same resolution (skip connections). Two residual blocks sit at
    the bottom. The step embedding is ``sinusoidal(step_embed_dim) -> Linear(4 *
    step_embed_dim) -> Mish`` (shared), then a per-block ``Linear(out_channels)``.

    Unlike Diffuser's U-Net, the full-resolution skip is also used (one extra up level),
    so the up path mirrors the down path exactly.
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
        multipliers = tuple(int(m) for m in multipliers)
        if not multipliers or min(multipliers) < 1:
            raise ValueError(f"multipliers must be a non-empty sequence of positive ints, got {multipliers}")
        if transition_dim < 1 or width < 1:
            raise ValueError(f"transition_dim and width must be positive, got {transition_dim}, {width}")
        factor = 2 ** (len(multipliers) - 1)
        if horizon < 1 or horizon % factor:
            raise ValueError(
                f"horizon {horizon} must be a positive multiple of 2**(len(multipliers)-1) = {factor} "
                f"(the U-Net halves the time axis {len(multipliers) - 1} times)"
            )
        self.transition_dim, self.horizon = transition_dim, horizon
        self.width, self.multipliers, self.step_embed_dim = width, multipliers, step_embed_dim

        step_feature_dim = 4 * step_embed_dim
        self.step_mlp = nn.Sequential(
            SinusoidalStepEmbedding(step_embed_dim), nn.Linear(step_embed_dim, step_feature_dim), Mish()
        )

        channels = [width * m for m in multipliers]

        self.down_levels, self.downsamples = down_path(transition_dim, channels, step_feature_dim)

        self.middle = nn.ModuleList(
            [
                ResidualTemporalBlock(channels[-1], channels[-1], step_feature_dim),
                ResidualTemporalBlock(channels[-1], channels[-1], step_feature_dim),
            ]
        )

        # Up level k sees (its input: channels[k]) + (skip: channels[k]) and outputs channels[k - 1].
        self.up_levels = nn.ModuleList()
        self.upsamples = nn.ModuleList()
        for level in reversed(range(len(channels))):
            out_channels = channels[max(level - 1, 0)]
            self.up_levels.append(
                nn.ModuleList(
                    [
                        ResidualTemporalBlock(2 * channels[level], out_channels, step_feature_dim),
                        ResidualTemporalBlock(out_channels, out_channels, step_feature_dim),
                    ]
                )
            )
            # Double the time axis, except after the last up level (already at full resolution).
            upsample: nn.Module = nn.Identity()
            if level > 0:
                upsample = nn.ConvTranspose1d(out_channels, out_channels, 4, stride=2, padding=1)
            self.upsamples.append(upsample)

        self.final = nn.Sequential(ConvBlock(width, width), nn.Conv1d(width, transition_dim, 1))

    def forward(self, x: torch.Tensor, step: torch.Tensor) -> torch.Tensor:
        """``x``: ``(batch, horizon, transition_dim)``; ``step``: ``(batch,)`` diffusion steps."""
        if x.ndim != 3 or x.shape[1] != self.horizon or x.shape[2] != self.transition_dim:
            raise ValueError(
                f"TemporalUnet expects (batch, {self.horizon}, {self.transition_dim}), got {tuple(x.shape)}"
            )
        step_features = self.step_mlp(step.reshape(-1).expand(x.shape[0]) if step.numel() == 1 else step)
        h = x.transpose(1, 2)  # (batch, channels, horizon)
        skips: list[torch.Tensor] = []
        for blocks, downsample in zip(self.down_levels, self.downsamples):
            for block in blocks:
                h = block(h, step_features)
            skips.append(h)
            h = downsample(h)
        for block in self.middle:
            h = block(h, step_features)
        for blocks, upsample in zip(self.up_levels, self.upsamples):
            h = torch.cat([h, skips.pop()], dim=1)
            for block in blocks:
                h = block(h, step_features)
            h = upsample(h)
        return self.final(h).transpose(1, 2)


# ----------------------------------------------------------------------------- Gaussian diffusion


_SCHEDULE_NAMES = (
    "betas",
    "alphas_cumprod",
    "alphas_cumprod_prev",
    "sqrt_alphas_cumprod",
    "sqrt_one_minus_alphas_cumprod",
    "posterior_variance",
    "posterior_log_variance_clipped",
    "posterior_mean_coef1",
    "posterior_mean_coef2",
)


def _posterior_terms(alphas_cumprod: torch.Tensor) -> dict[str, torch.Tensor]:
    """Schedule tensors derived from a (possibly respaced) ``alphas_cumprod`` sequence.

    ``beta_k = 1 - abar_k / abar_{k-1}`` (``abar_{-1} = 1``), so the full schedule and a
    respaced subsequence go through the same formulas. Float64 in, float64 out.
    """
    alphas_cumprod_prev = torch.cat([alphas_cumprod.new_ones(1), alphas_cumprod[:-1]])
    betas = 1 - alphas_cumprod / alphas_cumprod_prev
    alphas = 1 - betas
    posterior_variance = betas * (1 - alphas_cumprod_prev) / (1 - alphas_cumprod)
    terms = {
        "betas": betas,
        "alphas_cumprod": alphas_cumprod,
        "alphas_cumprod_prev": alphas_cumprod_prev,
        "sqrt_alphas_cumprod": alphas_cumprod.sqrt(),
        "sqrt_one_minus_alphas_cumprod": (1 - alphas_cumprod).sqrt(),
        "posterior_variance": posterior_variance,
        # The variance is 0 at step 0; clip before the log (the value there is never used for noise).
        "posterior_log_variance_clipped": posterior_variance.clamp(min=1e-20).log(),
        "posterior_mean_coef1": betas * alphas_cumprod_prev.sqrt() / (1 - alphas_cumprod),
        "posterior_mean_coef2": (1 - alphas_cumprod_prev) * alphas.sqrt() / (1 - alphas_cumprod),
    }
    assert set(terms) == set(_SCHEDULE_NAMES)
    return terms


def _gather(values: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """``values[index]`` reshaped to ``(batch, 1, 1)`` to broadcast over a trajectory batch."""
    return values[index].reshape(-1, 1, 1)


class GaussianDiffusion(nn.Module):
    """DDPM over trajectory windows with first-state in-painting and optional gradient guidance.

    ``prediction`` says what the network outputs: ``"x0"``, the clean window, or
    ``"v"`` (Salimans & Ho, 2022), ``v = sqrt(abar) eps - sqrt(1 - abar) x0``, from
    which ``x0 = sqrt(abar) x_i - sqrt(1 - abar) v``. With ``"v"`` a lightly noised
    window passes through almost unchanged, so the network's error reaches ``x0``
    scaled by ``sqrt(1 - abar)``; its samples were worse on the mazes, so "x0" is the
    default (docs/exicl.md, "The trajectory model"). Buffers hold the
    cosine schedule and the posterior ``q(x_{i-1} | x_i, x0)`` coefficients. Steps are
    indexed ``0 .. n_steps - 1`` (0 is the least noisy). All randomness goes through
    ``torch`` (the global RNG, or a ``generator`` where offered), so results are
    deterministic given seeds.
    """

    # Buffers registered in __init__ (declared for type checkers): the schedule, then the loss weights.
    betas: torch.Tensor
    alphas_cumprod: torch.Tensor
    alphas_cumprod_prev: torch.Tensor
    sqrt_alphas_cumprod: torch.Tensor
    sqrt_one_minus_alphas_cumprod: torch.Tensor
    posterior_variance: torch.Tensor
    posterior_log_variance_clipped: torch.Tensor
    posterior_mean_coef1: torch.Tensor
    posterior_mean_coef2: torch.Tensor
    loss_weights: torch.Tensor

    def __init__(
        self,
        model: TemporalUnet,
        horizon: int,
        transition_dim: int,
        observation_dim: int,
        n_steps: int = 20,
        action_weight: float = 1.0,
        prediction: str = "x0",
    ) -> None:
        super().__init__()
        if prediction not in ("x0", "v"):
            raise ValueError(f"prediction must be 'x0' or 'v', got {prediction!r}")
        self.prediction = prediction
        if model.horizon != horizon or model.transition_dim != transition_dim:
            raise ValueError(
                f"model is built for (horizon {model.horizon}, transition_dim {model.transition_dim}), "
                f"diffusion for ({horizon}, {transition_dim})"
            )
        if not 0 < observation_dim <= transition_dim:
            raise ValueError(f"observation_dim {observation_dim} must be in [1, transition_dim={transition_dim}]")
        if n_steps < 2:
            raise ValueError(f"n_steps must be >= 2, got {n_steps}")
        self.model = model
        self.horizon, self.transition_dim, self.observation_dim = horizon, transition_dim, observation_dim
        self.n_steps, self.action_weight = n_steps, float(action_weight)

        betas = cosine_beta_schedule(n_steps).to(torch.float64)
        for name, value in _posterior_terms(torch.cumprod(1 - betas, dim=0)).items():
            self.register_buffer(name, value.to(torch.float32))
        # Weighted L2: every element weighs 1, except the first timestep's actions (action_weight).
        weights = torch.ones(horizon, transition_dim)
        weights[0, observation_dim:] = self.action_weight
        self.register_buffer("loss_weights", weights)

    # --- conditioning -------------------------------------------------------------------------

    def apply_condition(self, x: torch.Tensor, condition_state: torch.Tensor) -> torch.Tensor:
        """In-paint the first state: a copy of ``x`` with ``x[:, 0, :observation_dim] = condition_state``."""
        x = x.clone()
        x[:, 0, : self.observation_dim] = condition_state
        return x

    def _check_condition(self, condition_state: torch.Tensor) -> torch.Tensor:
        if condition_state.ndim == 1:
            condition_state = condition_state[None]
        if condition_state.ndim != 2 or condition_state.shape[1] != self.observation_dim:
            raise ValueError(
                f"condition_state must be (batch, {self.observation_dim}), got {tuple(condition_state.shape)}"
            )
        return condition_state.to(self.betas.dtype)

    # --- forward process and training ---------------------------------------------------------

    def q_sample(self, x0: torch.Tensor, i: torch.Tensor, noise: torch.Tensor | None = None) -> torch.Tensor:
        """Noise ``x0`` to step ``i`` (``(batch,)`` ints in ``[0, n_steps - 1]``): ``q(x_i | x0)``."""
        if noise is None:
            noise = torch.randn_like(x0)
        return _gather(self.sqrt_alphas_cumprod, i) * x0 + _gather(self.sqrt_one_minus_alphas_cumprod, i) * noise

    def loss(
        self, x0: torch.Tensor, condition_state: torch.Tensor, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """Training loss on a batch of clean normalised windows ``x0`` ``(batch, horizon, transition_dim)``.

        Draws a uniform step and Gaussian noise per sample, noises ``x0``, in-paints
        ``condition_state`` (normally ``x0[:, 0, :observation_dim]``) into the noisy input,
        predicts ``x0`` (or ``v``) and returns the mean of the weighted squared error (weights:
        ``action_weight`` on the first timestep's actions, 1 elsewhere).
        """
        condition_state = self._check_condition(condition_state)
        batch = x0.shape[0]
        i = torch.randint(0, self.n_steps, (batch,), device=x0.device, generator=generator)
        noise = torch.randn(x0.shape, device=x0.device, dtype=x0.dtype, generator=generator)
        x_noisy = self.apply_condition(self.q_sample(x0, i, noise), condition_state)
        output = self.model(x_noisy, i)
        if self.prediction == "v":
            target = _gather(self.sqrt_alphas_cumprod, i) * noise - _gather(self.sqrt_one_minus_alphas_cumprod, i) * x0
        else:
            target = x0
        return ((output - target) ** 2 * self.loss_weights).mean()

    def predict_x0(self, x: torch.Tensor, i: torch.Tensor) -> torch.Tensor:
        """The network's estimate of the clean window from ``x`` at (original) steps ``i`` (batch,)."""
        output = self.model(x, i)
        if self.prediction == "x0":
            return output
        return _gather(self.sqrt_alphas_cumprod, i) * x - _gather(self.sqrt_one_minus_alphas_cumprod, i) * output

    # --- reverse process ----------------------------------------------------------------------

    def p_mean_variance(self, x: torch.Tensor, i: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Mean, variance and log-variance of ``p(x_{i-1} | x_i)``, each broadcastable to ``x``.

        The network's ``x0`` prediction (not clamped) is plugged into the posterior
        ``q(x_{i-1} | x_i, x0)``; ``i`` is ``(batch,)`` ints in ``[0, n_steps - 1]``.
        """
        return self._p_mean_variance(x, i, self._full_schedule(), i)

    def _p_mean_variance(
        self, x: torch.Tensor, index: torch.Tensor, schedule: dict[str, torch.Tensor], model_step: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """:meth:`p_mean_variance` on any schedule: ``index`` into ``schedule``, ``model_step`` for the net."""
        x0_predicted = self.predict_x0(x, model_step)
        coef_x0 = _gather(schedule["posterior_mean_coef1"], index)
        coef_x = _gather(schedule["posterior_mean_coef2"], index)
        return (
            coef_x0 * x0_predicted + coef_x * x,
            _gather(schedule["posterior_variance"], index),
            _gather(schedule["posterior_log_variance_clipped"], index),
        )

    def _full_schedule(self) -> dict[str, torch.Tensor]:
        return {name: getattr(self, name) for name in _SCHEDULE_NAMES}

    def respaced_schedule(self, respaced_steps: int) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Evenly spaced subsequence of ``respaced_steps`` steps (always including 0 and n_steps - 1).

        Returns the original step indices (used to query the network and the guide) and
        the schedule tensors recomputed from ``alphas_cumprod`` at those steps (DDPM
        respacing, Nichol & Dhariwal 2021).
        """
        if not 2 <= respaced_steps <= self.n_steps:
            raise ValueError(f"respaced_steps must be in [2, n_steps={self.n_steps}], got {respaced_steps}")
        steps = torch.linspace(0, self.n_steps - 1, respaced_steps, dtype=torch.float64).round().long()
        steps = steps.to(self.betas.device)
        terms = _posterior_terms(self.alphas_cumprod.to(torch.float64)[steps])
        return steps, {name: value.to(self.betas.dtype) for name, value in terms.items()}

    @torch.no_grad()
    def sample(
        self,
        condition_state: torch.Tensor,
        guide: Guide | None = None,
        guide_scale: float = 0.1,
        guide_steps: int = 2,
        stop_guidance_below: int = 2,
        generator: torch.Generator | None = None,
        respaced_steps: int | None = None,
        guide_clip: float | None = None,
    ) -> torch.Tensor:
        """Draw one plan per row of ``condition_state`` ``(batch, observation_dim)`` (normalised space).

        Starts from N(0, I) (``generator`` for reproducibility), in-paints the condition,
        then for each reverse step i: computes the posterior mean; if ``guide`` is given
        and ``i >= stop_guidance_below``, takes ``guide_steps`` gradient-ascent steps
        ``mean <- mean + guide_scale * posterior_variance * grad guide(mean, i)``,
        re-applying the condition after each. The gradient is taken on the posterior mean
        (Diffuser instead moves x_i and recomputes the mean; this saves a network pass per
        guide step). Noise ``exp(log_var / 2) * z`` is added except at the last step (i == 0).

        Only ``x`` is differentiated (``torch.autograd.grad`` w.r.t. the sample), so no
        parameter or ``.grad`` of the diffusion model or the guide is touched, and it works
        under an outer ``torch.no_grad()``. With ``respaced_steps`` (2..n_steps), samples
        with that many evenly spaced steps; ``i`` (for the network, the guide and
        ``stop_guidance_below``) is then the original step index.

        ``guide_clip`` caps the norm of each sample's guide gradient, so one plan with
        a huge cost gradient cannot be thrown off the data manifold.

        Returns ``(batch, horizon, transition_dim)`` with ``x[:, 0, :observation_dim]``
        equal to ``condition_state`` exactly.
        """
        condition_state = self._check_condition(condition_state).to(self.betas.device)
        batch = condition_state.shape[0]
        if respaced_steps is None:
            model_steps = torch.arange(self.n_steps, device=self.betas.device)
            schedule = self._full_schedule()
        else:
            model_steps, schedule = self.respaced_schedule(respaced_steps)

        shape = (batch, self.horizon, self.transition_dim)
        x = torch.randn(shape, generator=generator, device=self.betas.device, dtype=self.betas.dtype)
        x = self.apply_condition(x, condition_state)
        for k in reversed(range(len(model_steps))):
            index = torch.full((batch,), k, dtype=torch.long, device=x.device)
            step = model_steps[index]
            mean, variance, log_variance = self._p_mean_variance(x, index, schedule, step)
            mean = self.apply_condition(mean, condition_state)  # so a guide sees the true first state
            if guide is not None and int(model_steps[k]) >= stop_guidance_below:
                for _ in range(guide_steps):
                    gradient = _guide_gradient(guide, mean, step)
                    if guide_clip is not None:
                        norms = gradient.flatten(1).norm(dim=1).clamp(min=1e-12)[:, None, None]
                        gradient = gradient * (guide_clip / norms).clamp(max=1.0)
                    mean = self.apply_condition(mean + guide_scale * variance * gradient, condition_state)
            if k > 0:
                noise = torch.randn(shape, generator=generator, device=x.device, dtype=x.dtype)
                x = mean + (0.5 * log_variance).exp() * noise
            else:
                x = mean
            x = self.apply_condition(x, condition_state)
        return x


def noised_estimate(
    diffusion: GaussianDiffusion, x0: torch.Tensor, step: int, noise: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """The network's clean estimate of windows ``x0`` ``(N, horizon, transition_dim)`` noised to
    diffusion ``step`` with ``noise`` (same shape), first state in-painted as when planning; and
    that noisy input. Returns two ``(N, horizon, transition_dim)`` tensors."""
    steps = torch.full((len(x0),), step)
    noisy = diffusion.apply_condition(diffusion.q_sample(x0, steps, noise), x0[:, 0, : diffusion.observation_dim])
    with torch.no_grad():
        return diffusion.predict_x0(noisy, steps), noisy


def denoising_errors(
    diffusion: GaussianDiffusion, x0: torch.Tensor, scale: torch.Tensor, dims: Sequence[int], generator: torch.Generator
) -> dict[int, torch.Tensor]:
    """How far the network's clean estimate of noised windows lies from the windows.

    ``x0`` holds clean normalised windows ``(N, horizon, transition_dim)``. Each is noised to
    the diffusion steps 0, n/4, n/2 and n - 1, its first state in-painted as when planning, and
    the estimate's error on ``dims`` is measured in raw units (``scale``: the raw std of those
    dims, ``(len(dims),)``). Returns ``{step: (N, horizon) Euclidean distances}``.
    """
    dims = list(dims)
    errors = {}
    for i in sorted({0, diffusion.n_steps // 4, diffusion.n_steps // 2, diffusion.n_steps - 1}):
        estimate, _ = noised_estimate(diffusion, x0, i, torch.randn(x0.shape, generator=generator))
        errors[i] = ((estimate - x0)[..., dims] * scale).norm(dim=-1)
    return errors


def _guide_gradient(guide: Guide, x: torch.Tensor, step: torch.Tensor) -> torch.Tensor:
    """``d sum(guide(x, step)) / dx``, computed w.r.t. a detached copy of ``x`` only."""
    with torch.enable_grad():
        x_leaf = x.detach().requires_grad_(True)
        value = guide(x_leaf, step)
        if value.shape != (x.shape[0],):
            raise ValueError(f"guide must return one value per sample ({x.shape[0]},), got {tuple(value.shape)}")
        if not value.requires_grad:  # a guide that ignores x (e.g. a zero cost) has no gradient
            return torch.zeros_like(x)
        (gradient,) = torch.autograd.grad(value.sum(), x_leaf)
    return gradient.detach()


# ----------------------------------------------------------------------------- config and data


@dataclass(frozen=True)
class DiffusionConfig:
    """Hyper-parameters of the trajectory diffusion model (defaults: Diffuser-sized)."""

    horizon: int = 32  # transitions per planned window (multiple of 2**(len(multipliers)-1))
    n_steps: int = 20  # diffusion steps of the DDPM
    width: int = 32  # channels of the U-Net's first level
    multipliers: tuple[int, ...] = (1, 2, 4, 8)  # channel multiplier per U-Net level
    step_embed_dim: int = 32  # size of the sinusoidal diffusion-step embedding
    action_weight: float = 1.0  # loss weight on the first timestep's actions
    prediction: str = "x0"  # what the network outputs: the clean window "x0" or "v" (see GaussianDiffusion)

    @classmethod
    def quick(cls) -> DiffusionConfig:
        """A CPU-friendly configuration (~0.3M parameters) for smoke runs and tests."""
        return cls(width=16, multipliers=(1, 2, 4))


def build_diffusion(config: DiffusionConfig, observation_dim: int, action_dim: int) -> GaussianDiffusion:
    """A :class:`GaussianDiffusion` with its :class:`TemporalUnet`, sized by ``config``."""
    transition_dim = observation_dim + action_dim
    model = TemporalUnet(
        transition_dim, config.horizon, config.width, config.multipliers, config.step_embed_dim
    )
    return GaussianDiffusion(
        model, config.horizon, transition_dim, observation_dim, config.n_steps, config.action_weight, config.prediction
    )


def make_windows(
    trajectories_obs: Sequence[np.ndarray],
    trajectories_actions: Sequence[np.ndarray],
    horizon: int,
    pad_end: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """All length-``horizon`` windows of consecutive transitions ``(s_t, a_t)`` of every episode.

    Episode ``e`` has observations ``(T + 1, obs_dim)`` and actions ``(T, act_dim)``; its
    transitions are ``concat(obs[:-1], actions)`` (the final observation has no action
    and is dropped). An episode with ``T >= horizon`` gives the ``T - horizon + 1`` windows
    starting at ``t = 0 .. T - horizon``. An episode with ``0 < T < horizon`` gives one
    window starting at 0, padded at the end by repeating its last ``(s_t, a_t)`` pair (a
    constant tail, rather than zeros that would be out of distribution once normalised,
    or dropping the episode and its end-of-episode behaviour); episodes with ``T == 0``
    give none.

    With ``pad_end``, every step ``t = 0 .. T - 1`` starts a window, and windows that run
    past the end are padded the same way (Diffuser's ``use_padding``). Then every episode
    contributes windows in proportion to its length; without it, an episode shorter than
    the horizon gives one window while a long one gives ``T - horizon + 1``, which
    under-represents short (e.g. goal-reaching shortcut) episodes in the window data.

    Returns ``windows`` (float32, ``(num_windows, horizon, obs_dim + act_dim)``) and
    ``starts`` (int64, ``(num_windows, 2)``: episode index and start step ``t``), so
    callers can attach returns or costs to each window afterwards.
    """
    if horizon < 1:
        raise ValueError(f"horizon must be >= 1, got {horizon}")
    if len(trajectories_obs) != len(trajectories_actions):
        raise ValueError(
            f"{len(trajectories_obs)} observation arrays but {len(trajectories_actions)} action arrays"
        )
    windows: list[np.ndarray] = []
    starts: list[np.ndarray] = []
    transition_dim: int | None = None
    for episode, (obs, actions) in enumerate(zip(trajectories_obs, trajectories_actions)):
        obs, actions = np.asarray(obs, dtype=np.float32), np.asarray(actions, dtype=np.float32)
        if actions.ndim == 1:
            actions = actions[:, None]
        if obs.ndim != 2 or actions.ndim != 2 or obs.shape[0] != actions.shape[0] + 1:
            raise ValueError(
                f"episode {episode}: expected obs (T+1, obs_dim) and actions (T, act_dim), "
                f"got {obs.shape} and {actions.shape}"
            )
        transitions = np.concatenate([obs[:-1], actions], axis=1)  # (T, D)
        if transition_dim is None:
            transition_dim = transitions.shape[1]
        elif transitions.shape[1] != transition_dim:
            raise ValueError(f"episode {episode}: transition dim {transitions.shape[1]}, others {transition_dim}")
        length = transitions.shape[0]
        if length == 0:
            continue
        if pad_end:
            padded = np.concatenate([transitions, np.repeat(transitions[-1:], horizon - 1, axis=0)])
            view = np.lib.stride_tricks.sliding_window_view(padded, horizon, axis=0)[:length]
            windows.append(view.transpose(0, 2, 1))
            t = np.arange(length, dtype=np.int64)
            starts.append(np.stack([np.full_like(t, episode), t], axis=1))
            continue
        if length < horizon:
            padding = np.repeat(transitions[-1:], horizon - length, axis=0)
            windows.append(np.concatenate([transitions, padding])[None])
            starts.append(np.array([[episode, 0]], dtype=np.int64))
            continue
        view = np.lib.stride_tricks.sliding_window_view(transitions, horizon, axis=0)  # (N, D, H)
        windows.append(view.transpose(0, 2, 1))
        t = np.arange(length - horizon + 1, dtype=np.int64)
        starts.append(np.stack([np.full_like(t, episode), t], axis=1))
    if not windows:
        return np.zeros((0, horizon, transition_dim or 0), np.float32), np.zeros((0, 2), np.int64)
    return np.ascontiguousarray(np.concatenate(windows), dtype=np.float32), np.concatenate(starts)
