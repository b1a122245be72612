"""ExICL algorithms: PPO-Lagrangian experts, datasets, evaluation (and, soon, ExICL itself)."""

__version__ = "0.1.0"
