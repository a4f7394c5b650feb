"""What the image encoders share: the PushT images and the input check."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gpi.data.replay import read_replay_buffer
from gpi.training import load_checkpoint

__all__ = ["IMAGE_SHAPE", "check_images", "load_pusht_images", "to_signed_tensor"]

IMAGE_SHAPE = (96, 96, 3)  # PushT's pixel observations


def load_pusht_images(path: str | Path):
    """(images uint8 (N, 96, 96, 3), block poses (N, 3), agent positions (N, 2),
    episode_ends) of the PushT replay buffer at `path` (the download, or
    ../shared/data/pusht)."""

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


def to_signed_tensor(images: np.ndarray):
    """uint8/float (B, H, W, 3) 0..255 → float tensor (B, 3, H, W) in [−1, 1], the
    same at train and run time."""
    import torch

    x = torch.as_tensor(np.ascontiguousarray(images), dtype=torch.float32)
    return (x.permute(0, 3, 1, 2) / 255.0 - 0.5) / 0.5


class CheckpointEncoder:
    """What every trained image encoder shares: a config and a torch model, loaded from
    a checkpoint folder (safetensors + JSON), its size and its description. A
    subclass names its `kind`, its `config_class`, the `build` function that makes
    its model from a config, and which parameters it keeps to act (`_parameters`)."""

    kind = ""
    config_class = None
    build = None

    def __init__(self, config, model):
        self.config = config
        self.model = model.eval()

    def _parameters(self):
        return self.model.parameters()

    @property
    def nbytes(self) -> int:
        return int(sum(p.numel() * p.element_size() for p in self._parameters()))

    def to_dict(self) -> dict:
        return {"kind": self.kind, "config": self.config.to_dict()}

    @classmethod
    def load(cls, folder: str | Path):
        """From a folder written by the encoder's training function."""

        cfg, model, _ = load_checkpoint(folder, cls.kind, cls.config_class, cls.build)
        return cls(cfg, model)
