"""A trained expert as a plain ``obs -> action`` function."""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np

from exicl_algos.ppo_lagrangian import PPOLagrangian

MODEL_FILE = "model.zip"
NORMALIZER_FILE = "vecnormalize.pkl"


class ExpertPolicy:
    """Deterministic (mean) action of a saved PPO-Lagrangian expert.

    Applies the observation normalisation the expert was trained with, so it
    takes raw env observations, one ``(obs_dim,)`` or a batch ``(N, obs_dim)``.
    """

    def __init__(self, directory: str | Path) -> None:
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

    def normalise(self, obs: np.ndarray) -> np.ndarray:
        if self._obs_rms is None:
            return obs
        scaled = (obs - self._obs_rms.mean) / np.sqrt(self._obs_rms.var + self._eps)
        return np.clip(scaled, -self._clip, self._clip).astype(np.float32)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        action, _ = self.model.predict(self.normalise(np.asarray(obs)), deterministic=True)
        return action
