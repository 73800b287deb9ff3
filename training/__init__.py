"""Training learned policies against uavtrack_env (Stable-Baselines3 PPO)."""
