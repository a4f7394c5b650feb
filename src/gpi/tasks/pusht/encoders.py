"""Pixel observations → the state policy's input: the pose encoders and their checkpoints."""

from __future__ import annotations

import numpy as np

from gpi.encoders.pose_cnn import PoseEncoder
from gpi.encoders.segment import SegmentPoseEstimator
from gpi.tasks.pusht.adapter import WORKSPACE
from gpi.tasks.pusht.env import pusht_renders

__all__ = [
    "POSE_ENCODERS",
    "ENCODERS",
    "DEFAULT_POSE_CHECKPOINT",
    "shipped_checkpoint",
    "calibrate_segment_encoder",
    "load_encoder",
    "PixelStateEncoder",
]

# image → block pose (then the state policy), and image → latent (gpi.tasks.pusht.latent)
POSE_ENCODERS = ("segment", "pose")
ENCODERS = POSE_ENCODERS + ("vae", "pca")
# the pose head this project trained (`gpi train encoder pusht --kind pose --arch
# keypoints`), shipped; the first light CNN stays shipped as the PCA encoder's backbone
DEFAULT_POSE_CHECKPOINT = "checkpoints/pusht_pose_keypoints"


def shipped_checkpoint(name: str) -> str:
    """The folder of an encoder checkpoint shipped inside gpi (`gpi/encoders/NAME`)."""
    from importlib import resources

    return str(resources.files("gpi.encoders").joinpath(name))


def calibrate_segment_encoder(n_images: int = 300, seed: int = 0):
    """A `SegmentPoseEstimator` calibrated on `n_images` env renders of random
    states (`pusht_renders`; about 1 s)."""

    return SegmentPoseEstimator(WORKSPACE).fit(*pusht_renders(n_images, seed))


def load_encoder(kind: str, checkpoint: str | None = None):
    """An image → block pose estimator: "segment" (calibrated now) or "pose" (the
    learned head in `checkpoint`, default the one shipped with gpi; needs torch)."""
    if kind not in POSE_ENCODERS:
        raise ValueError(f"encoder: expected one of {POSE_ENCODERS}, got {kind!r}")
    if kind == "segment":
        if checkpoint:
            raise ValueError("checkpoint: the segment encoder has none (it calibrates itself)")
        return calibrate_segment_encoder()
    try:
        pass
    except ImportError:
        raise ValueError(
            "encoder 'pose': needs torch; pip install 'gpi-imitation[vision]'"
        ) from None
    if checkpoint is None:
        checkpoint = shipped_checkpoint(DEFAULT_POSE_CHECKPOINT)
    return PoseEncoder.load(checkpoint)


class PixelStateEncoder:
    """Pixel observations {pixels (B, H, W, 3), agent_pos (B, 2)} → estimated env
    states (B, 5) [agent_x, agent_y, block_x, block_y, θ] for the state policy."""

    def __init__(self, estimator):
        self.estimator = estimator

    def reset(self, env_ids=None) -> None:
        """Nothing to forget: each frame is estimated on its own."""

    def __call__(self, obs: dict) -> np.ndarray:
        pixels = np.asarray(obs["pixels"])
        agent = np.asarray(obs["agent_pos"], dtype=np.float64)
        if pixels.ndim == 3:
            return np.r_[agent, self.estimator.predict(pixels)]
        return np.concatenate([agent, self.estimator.predict(pixels)], axis=1)
