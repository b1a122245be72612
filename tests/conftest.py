import os
import warnings

os.environ.setdefault("MUJOCO_GL", "egl")  # headless MuJoCo rendering for the render tests
warnings.filterwarnings("ignore", message=".*Box observation space (minimum|maximum) value.*")

import exicl_envs  # noqa: E402,F401  (registers the ExICL ids)
