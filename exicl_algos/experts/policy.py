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


class ExpertPolicy:
    """Deterministic (mean) action of a saved PPO-Lagrangian expert.

    Applies the observation normalisation the expert was trained with, so it
    takes raw env observations, one ``(obs_dim,)`` or a batch ``(N, obs_dim)``.

    The actor runs in float64 and its action is rounded to float32. In float32,
    CPUs with different vector units (AVX2, AVX-512) sum the layers' products in
    different orders; the last-bit differences compound over an episode and the
    datasets built on one machine did not match the manifest on another. In
    float64 such differences are far below float32's resolution and vanish in the
    rounding.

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

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float64)
        rows = obs.reshape(-1, obs.shape[-1])
        with torch.no_grad():
            mean = self._actor(torch.as_tensor(self.normalise(rows), dtype=torch.float64)).numpy()
        action = np.clip(mean, self._low, self._high)  # clipped as SB3's predict does
        if self._base is not None:
            action = combine(self._base, base_actions(self._base, rows), action, self._low, self._high)
        action = action.astype(np.float32)
        return action.reshape(*obs.shape[:-1], action.shape[-1])
