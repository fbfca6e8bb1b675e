"""adasac_jax: functional SAC, improved SAC, PPO and Q-learning on MJX navigation."""
