"""Pieces the offline baselines share: an MLP, a batched torch policy, resumable training."""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from exicl_algos.atomic import write_json
from exicl_algos.checkpoints import load_checkpoint, read_json, save_checkpoint
from exicl_algos.exicl.diffusion import Normalizer


def mlp(in_dim: int, out_dim: int, hidden: tuple[int, ...], out_activation: nn.Module | None = None) -> nn.Sequential:
    """Linear-ReLU stack ``in_dim -> hidden... -> out_dim``."""
    layers: list[nn.Module] = []
    for width in hidden:
        layers += [nn.Linear(in_dim, width), nn.ReLU()]
        in_dim = width
    layers.append(nn.Linear(in_dim, out_dim))
    if out_activation is not None:
        layers.append(out_activation)
    return nn.Sequential(*layers)


class TanhPolicy(nn.Module):
    """Deterministic policy: normalised observation -> tanh -> the action box."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...], low: np.ndarray, high: np.ndarray) -> None:
        super().__init__()
        self.net = mlp(obs_dim, act_dim, hidden, nn.Tanh())
        self.register_buffer("scale", torch.as_tensor((high - low) / 2, dtype=torch.float32))
        self.register_buffer("offset", torch.as_tensor((high + low) / 2, dtype=torch.float32))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(obs) * self.scale + self.offset


class BatchedTorchPolicy:
    """Wraps a policy network for the evaluator: raw ``(N, obs_dim)`` -> ``(N, act_dim)``."""

    def __init__(self, network: nn.Module, obs_normalizer: Normalizer) -> None:
        self.network = network.eval()
        self.obs_normalizer = obs_normalizer

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        x = torch.as_tensor(self.obs_normalizer.normalize(np.atleast_2d(obs)), dtype=torch.float32)
        with torch.no_grad():
            return self.network(x).numpy().astype(np.float64)


def load_normalizer(path: Path) -> Normalizer:
    return Normalizer().load_state_dict(read_json(path))


def fit_normalizer(path: Path, data: np.ndarray) -> Normalizer:
    """Load the normaliser saved at ``path`` (a resumed run), or fit it on ``data`` and save it."""
    if path.is_file():
        return load_normalizer(path)
    normalizer = Normalizer().fit(data)
    write_json(path, normalizer.state_dict())
    return normalizer


def train_resumable(
    name: str,
    modules: dict[str, nn.Module],
    optimizers: dict[str, torch.optim.Optimizer],
    update: Callable[[torch.Generator], dict[str, float]],
    steps: int,
    seed: int,
    path: Path,
    checkpoint_every: int,
    progress: bool,
) -> dict[str, float]:
    """Call ``update(generator)`` ``steps`` times, checkpointing modules, optimisers and
    the step to ``path``; rerunning resumes from the checkpoint. Returns the last losses."""
    done, losses = 0, {}
    generator = torch.Generator().manual_seed(seed)
    if path.is_file():
        state = load_checkpoint(path)
        for key, module in modules.items():
            module.load_state_dict(state["modules"][key])
        for key, optimizer in optimizers.items():
            optimizer.load_state_dict(state["optimizers"][key])
        done, losses = state["step"], state["losses"]
        generator.set_state(state["generator"])  # the batches continue exactly where they stopped
    bar = tqdm(total=steps, initial=done, desc=f"train {name}", disable=not progress, unit="step")
    while done < steps:
        losses = update(generator)
        for key, value in losses.items():
            if not np.isfinite(value):
                raise FloatingPointError(f"{name}: loss {key} became {value} at step {done}")
        done += 1
        bar.update(1)
        if done % 100 == 0:
            bar.set_postfix({k: f"{v:.4f}" for k, v in losses.items()})
        if done % checkpoint_every == 0 or done == steps:
            save_checkpoint(
                {
                    "modules": {k: m.state_dict() for k, m in modules.items()},
                    "optimizers": {k: o.state_dict() for k, o in optimizers.items()},
                    "step": done,
                    "losses": losses,
                    "generator": generator.get_state(),
                },
                path,
            )
    bar.close()
    return losses
