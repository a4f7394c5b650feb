"""What the image encoders share: the PushT images and the input check."""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["IMAGE_SHAPE", "check_images", "load_pusht_images"]

IMAGE_SHAPE = (96, 96, 3)  # PushT's pixel observations


def load_pusht_images(path: str | Path):
    """(images uint8 (N, 96, 96, 3), block poses (N, 3), agent positions (N, 2),
    episode_ends) of the PushT replay buffer at `path` (the download, or
    ../shared/data/pusht)."""
    from gpi.data.replay import read_replay_buffer

    buf = read_replay_buffer(path, keys=("img", "state"))
    images = np.clip(np.rint(buf.data["img"]), 0, 255).astype(np.uint8)
    state = buf.data["state"].astype(np.float64)
    return images, state[:, 2:5], state[:, 0:2], buf.episode_ends


def check_images(images: np.ndarray) -> np.ndarray:
    """(B, 96, 96, 3) or (96, 96, 3) uint8 images, else a ValueError naming what is wrong."""
    images = np.asarray(images)
    if images.dtype != np.uint8:
        raise ValueError(f"images: expected uint8 0..255 (the env's pixels), got {images.dtype}")
    if images.shape[-3:] != IMAGE_SHAPE or images.ndim not in (3, 4):
        raise ValueError(f"images: expected (B, 96, 96, 3) or (96, 96, 3), got {images.shape}")
    return images
