"""Datasets: one entry for demonstrations (`load_demos`, a registry of readers), the
Diffusion Policy replay-buffer reader, verified downloads, embedded demos."""

from gpi.data.registry import READERS, DemoSet, load_demos, register_reader

__all__ = ["READERS", "DemoSet", "load_demos", "register_reader"]
