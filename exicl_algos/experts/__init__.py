"""PPO-Lagrangian experts: recipes, shaping, training, loading, cards."""
