"""Training of the learned baselines (BC, PPO): the code that needs data or the environment."""
