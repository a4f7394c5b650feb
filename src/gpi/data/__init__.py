"""Datasets: readers for the Diffusion Policy replay buffer, downloads, embedded demos."""
