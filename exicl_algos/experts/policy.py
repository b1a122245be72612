"""A trained expert as a plain ``obs -> action`` function."""

from __future__ import annotations

import copy
import pickle
from pathlib import Path

import gymnasium
import numpy as np
import torch

from exicl_algos.experts.residual import base_actions, base_controller, combine, read_residual_base
from exicl_algos.ppo_lagrangian import PPOLagrangian

MODEL_FILE = "model.zip"
NORMALIZER_FILE = "vecnormalize.pkl"
_BLOCK_ELEMENTS = 1 << 20  # products FixedOrderMLP holds at once (8 MiB of float64)


def tree_sum(terms: np.ndarray) -> np.ndarray:
    """Sum over the first axis by a fixed tree of elementwise adds: the first half plus the second, until one is left.

    Every add is one IEEE operation, rounded the same on every CPU, in an order this code
    fixes (not a BLAS kernel, nor numpy's reduction loop). The length must be a power of two.
    """
    if len(terms) & (len(terms) - 1):
        raise ValueError(f"tree_sum needs a power-of-two length, got {len(terms)}")
    while len(terms) > 1:
        half = len(terms) // 2
        terms = terms[:half] + terms[half:]
    return terms[0]


class FixedOrderMLP:
    """A torch ``Sequential`` of ``Linear`` and ``Tanh`` layers, evaluated in float64 the same on every CPU.

    ``Linear``: each product is one IEEE multiply and each sum a :func:`tree_sum` (the
    inputs zero-padded to a power of two), with no matmul kernel in between. ``Tanh``:
    torch's, whose DEFAULT, AVX2 and AVX-512 kernels agree bit for bit in float64 (numpy's
    SIMD and scalar ``tanh`` do not).
    """

    def __init__(self, module: torch.nn.Module) -> None:
        self.layers = []  # (weight^T zero-padded to (2^k, out), bias), or "tanh"
        for layer in module.modules():
            if isinstance(layer, torch.nn.Linear):
                weight = layer.weight.detach().double().numpy().T
                padded = np.zeros((1 << (len(weight) - 1).bit_length(), weight.shape[1]))
                padded[: len(weight)] = weight
                self.layers.append((padded, layer.bias.detach().double().numpy().copy()))
            elif isinstance(layer, torch.nn.Tanh):
                self.layers.append("tanh")
            elif not isinstance(layer, torch.nn.Sequential):
                raise ValueError(f"FixedOrderMLP takes Linear and Tanh layers only, not {type(layer).__name__}")

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """``(N, in)`` float64 -> ``(N, out)`` float64; a row gives the same bits alone or in a batch."""
        x = np.asarray(x, dtype=np.float64)
        for layer in self.layers:
            if layer == "tanh":
                x = torch.tanh(torch.from_numpy(x)).numpy()
                continue
            weight, bias = layer
            inputs = np.zeros((weight.shape[0], len(x)))  # (in padded, N): the summed axis first
            inputs[: x.shape[1]] = x.T
            rows = max(1, _BLOCK_ELEMENTS // weight.size)  # bounds the (in, rows, out) products
            x = np.concatenate(
                [tree_sum(inputs[:, i : i + rows, None] * weight[:, None, :]) + bias for i in range(0, len(x), rows)]
            )
        return x


class ExpertPolicy:
    """Deterministic (mean) action of a saved PPO-Lagrangian expert.

    Applies the observation normalisation the expert was trained with, so it
    takes raw env observations, one ``(obs_dim,)`` or a batch ``(N, obs_dim)``.

    The actor runs in float64 without a matmul kernel (:class:`FixedOrderMLP`) and
    its action is rounded to float32. MKL (torch) and OpenBLAS (numpy) pick their
    kernels by CPU, and the kernels sum the products in different orders; without
    them the float64 action is bit-identical on every x86-64 CPU, and so are the
    datasets. In float32 the kernels' differences broke the manifest check across
    AVX2 and AVX-512 machines. In float64 they are far below float32's resolution,
    but not always: a mean near 0, where float32's steps are finest, can round the
    other way, and the episode diverges from there (one action in the Ant expert's
    49 048 steps did, and its data differed between machines).

    A residual expert (``policy.json`` names its base controller, see
    ``exicl_algos.experts.residual``) acts ``clip(base(obs) + policy mean)``.
    """

    def __init__(self, directory: str | Path, base: str | None = None) -> None:
        """``base``: act on this residual base instead of the recorded one (a probe of the
        policy under another controller; None: the one in ``policy.json``)."""
        directory = Path(directory)
        model_path = directory / MODEL_FILE
        if not model_path.is_file():
            raise FileNotFoundError(
                f"no expert checkpoint at {model_path}; train one with `exicl experts train --env ID`"
            )
        self.model = PPOLagrangian.load(model_path, device="cpu")
        self._obs_rms = None
        normalizer = directory / NORMALIZER_FILE
        if normalizer.is_file():
            with open(normalizer, "rb") as f:
                vec_normalize = pickle.load(f)
            if vec_normalize.norm_obs:
                self._obs_rms = vec_normalize.obs_rms
                self._clip, self._eps = vec_normalize.clip_obs, vec_normalize.epsilon
        policy = self.model.policy
        space = self.model.action_space
        if policy.squash_output or not isinstance(space, gymnasium.spaces.Box):
            raise ValueError(f"{model_path}: expected an unsquashed Gaussian policy on a Box action space")
        # The mean action of SB3's MlpPolicy: flatten, the actor MLP, then the action head.
        self._actor = copy.deepcopy(torch.nn.Sequential(policy.mlp_extractor.policy_net, policy.action_net)).double()
        self._mlp = FixedOrderMLP(self._actor)  # what acts: _actor's matmuls sum in a CPU-dependent order
        self._low, self._high = space.low.astype(np.float64), space.high.astype(np.float64)
        recorded = read_residual_base(directory)
        if base is not None and not recorded:
            raise ValueError(f"{directory} holds a plain expert, not a residual one: it has no base to replace")
        base = base or recorded
        self._base = base_controller(base) if base else None

    def normalise(self, obs: np.ndarray) -> np.ndarray:
        if self._obs_rms is None:
            return obs
        scaled = (obs - self._obs_rms.mean) / np.sqrt(self._obs_rms.var + self._eps)
        return np.clip(scaled, -self._clip, self._clip)

    def action64(self, obs: np.ndarray) -> np.ndarray:
        """The action in float64, before its rounding to float32: bit-identical on every CPU."""
        obs = np.asarray(obs, dtype=np.float64)
        rows = obs.reshape(-1, obs.shape[-1])
        action = np.clip(self._mlp(self.normalise(rows)), self._low, self._high)  # clipped as SB3's predict does
        if self._base is not None:
            action = combine(self._base, base_actions(self._base, rows), action, self._low, self._high)
        return action.reshape(*obs.shape[:-1], action.shape[-1])

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.action64(obs).astype(np.float32)
