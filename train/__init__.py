"""Training, export and loading of learned policies (Stable-Baselines3)."""
