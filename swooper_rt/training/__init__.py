"""Training tools (extra ``train``): PPO with Stable-Baselines3 and export to policy files."""
