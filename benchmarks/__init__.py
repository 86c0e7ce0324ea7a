"""Benchmarks of reciperl against Stable-Baselines3 (not part of the installed package)."""
