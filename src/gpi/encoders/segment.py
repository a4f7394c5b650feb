"""Segmentation-based block pose (appendix C.5): mask → centroid and orientation.

The paper segments the T with SAM; its weights cannot be downloaded here, so
the default segmenter is a classical colour test (the block is drawn in one
slate-grey colour; anti-aliased edges are blends with the white floor), and
any callable image → bool mask can replace it (`segmenter=`).

From the mask: the centroid and the second moments give the T's axes, but a
mask's centroid is not the block's body origin (it sits along the stem), and
second moments only fix the orientation modulo π. So `fit` calibrates, from
images with known poses: which principal axis is the T's symmetry axis, the
sign of the third moment along it (the bar side is heavier), and the
centroid's offset in the block frame. `predict` then returns (x, y, θ) in
workspace pixels: θ from the symmetry axis and the third moment, the origin
as centroid − R(θ)·offset.
"""

from __future__ import annotations

import json
from collections.abc import Callable

import numpy as np

__all__ = ["SLATE", "colour_mask", "mask_moments", "SegmentPoseEstimator"]

SLATE = np.array([119.0, 136.0, 153.0])  # the block's colour (LightSlateGray)
_WHITE = 255.0


# what the block is drawn over: the floor, and the light-green goal region
_BACKGROUNDS = (np.array([255.0, 255.0, 255.0]), np.array([144.0, 238.0, 144.0]))


def colour_mask(image: np.ndarray) -> np.ndarray:
    """Block coverage per pixel of an RGB image (H, W, 3), 0..255, in [0, 1].

    A pixel on the line from a background colour (floor or goal) to slate is
    covered by the block in proportion to how far along it is: anti-aliased
    edges give fractions, which keeps the moments below pixel accuracy.
    """
    px = np.asarray(image, dtype=np.float64)
    best = np.zeros(px.shape[:-1])
    for bg in _BACKGROUNDS:
        d = bg - px
        ref = bg - SLATE
        alpha = d @ ref / (ref @ ref)
        resid = np.linalg.norm(d - alpha[..., None] * ref, axis=-1)
        best = np.maximum(best, np.where(resid < 12.0, np.clip(alpha, 0.0, 1.0), 0.0))
    return np.where(best > 0.35, best, 0.0)  # fainter: the floor's grey grid lines


def mask_moments(mask: np.ndarray, scale: float):
    """(centroid (2,), covariance (2, 2), points − centroid (P, 2), weights (P,)) of
    a mask (bool, or coverage in [0, 1]) in workspace units (pixel centres ×
    scale; x = column, y = row)."""
    w_img = np.asarray(mask, dtype=np.float64)
    rows, cols = np.nonzero(w_img > 0)
    w = w_img[rows, cols]
    if w.sum() < 3:
        raise ValueError("segment: the block mask covers fewer than 3 pixels")
    pts = np.stack([cols + 0.5, rows + 0.5], axis=1) * scale
    c = w @ pts / w.sum()
    r = pts - c
    return c, (r * w[:, None]).T @ r / w.sum(), r, w


def _rot(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


class SegmentPoseEstimator:
    """Block pose from a segmentation mask, calibrated on images of known pose.

    Args:
        workspace: side of the workspace in the state's units (512 px).
        segmenter: image → mask (bool, or coverage in [0, 1]); default `colour_mask`.
    """

    def __init__(self, workspace: float = 512.0, segmenter: Callable | None = None):
        self.workspace = workspace
        self.segmenter = segmenter

    def _mask(self, image):
        return (self.segmenter or colour_mask)(image)

    def fit(self, images: np.ndarray, poses: np.ndarray) -> SegmentPoseEstimator:
        """Calibrate on images (B, H, W, 3) of blocks at poses (B, 3) [x, y, θ]."""
        images, poses = np.asarray(images), np.asarray(poses, dtype=np.float64)
        if images.ndim != 4 or poses.shape != (images.shape[0], 3):
            raise ValueError(
                f"fit: expected images (B, H, W, 3) and poses (B, 3), got {images.shape} "
                f"and {poses.shape}"
            )
        self.scale_ = self.workspace / images.shape[2]
        major, skew, offsets = [], [], []
        for img, (x, y, th) in zip(images, poses):
            try:
                c, cov, r, wt = mask_moments(self._mask(img), self.scale_)
            except ValueError:
                continue
            axis_y = np.array([-np.sin(th), np.cos(th)])  # the T's symmetry axis
            w, v = np.linalg.eigh(cov)
            major.append(abs(v[:, 1] @ axis_y) > abs(v[:, 0] @ axis_y))
            skew.append(wt @ (r @ axis_y) ** 3)
            offsets.append(_rot(-th) @ (c - np.array([x, y])))
        if len(offsets) < 10:
            raise ValueError(f"fit: only {len(offsets)} images had a usable block mask")
        self.symmetry_is_major_ = bool(np.mean(major) > 0.5)
        self.skew_sign_ = float(np.sign(np.median(skew)))
        self.offset_ = np.median(np.array(offsets), axis=0)
        return self

    def predict(self, images: np.ndarray) -> np.ndarray:
        """Block poses (B, 3) [x, y, θ] for images (B, H, W, 3) (or one image)."""
        images = np.asarray(images)
        single = images.ndim == 3
        out = np.array([self._pose(img) for img in (images[None] if single else images)])
        return out[0] if single else out

    def _pose(self, image) -> np.ndarray:
        c, cov, r, wt = mask_moments(self._mask(image), self.scale_)
        w, v = np.linalg.eigh(cov)
        axis = v[:, 1] if self.symmetry_is_major_ else v[:, 0]
        if np.sign(wt @ (r @ axis) ** 3) != self.skew_sign_:
            axis = -axis
        theta = float(np.arctan2(-axis[0], axis[1]))
        p = c - _rot(theta) @ self.offset_
        return np.array([p[0], p[1], theta])

    @property
    def nbytes(self) -> int:
        """What it keeps to act: the calibration (offset, scale, axis, sign)."""
        return int(self.offset_.nbytes + 3 * 8)

    # -- saving (JSON, no pickle) ------------------------------------------------------
    def to_dict(self) -> dict:
        return {
            "kind": "segment",
            "workspace": self.workspace,
            "scale": self.scale_,
            "symmetry_is_major": self.symmetry_is_major_,
            "skew_sign": self.skew_sign_,
            "offset": self.offset_.tolist(),
        }

    @classmethod
    def from_dict(cls, d: dict, segmenter: Callable | None = None) -> SegmentPoseEstimator:
        if d.get("kind") != "segment":
            raise ValueError(f"encoder: expected kind 'segment', got {d.get('kind')!r}")
        est = cls(workspace=float(d["workspace"]), segmenter=segmenter)
        est.scale_ = float(d["scale"])
        est.symmetry_is_major_ = bool(d["symmetry_is_major"])
        est.skew_sign_ = float(d["skew_sign"])
        est.offset_ = np.asarray(d["offset"], dtype=np.float64)
        return est

    def __repr__(self) -> str:
        return json.dumps(self.to_dict()) if hasattr(self, "offset_") else "SegmentPoseEstimator()"
