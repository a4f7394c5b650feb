"""Baselines run in gpi's own harness: Diffusion Policy (extra `baselines`) and kNN."""
