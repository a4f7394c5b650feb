"""Frozen backbone features + PCA (appendix C.3): a latent with no training of its own.

The backbone of a trained pose head (frozen) gives a descriptor ψ(I) per
frame; the descriptors of the last `window` frames (2, the paper's
obs_horizon) are concatenated, projected to 16 principal components
(scikit-learn's IncrementalPCA, fitted in batches on the demos' windows),
and L2-normalised; the policy compares them by cosine. At an episode's
start the window repeats the first frame, for the demos and at run time.

Saved as `pca.npz` (mean, components, explained variance: plain arrays)
plus `config.json` naming the backbone checkpoint and its sha256, which
loading checks. Needs torch (the backbone) and scikit-learn (fitting only).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from gpi.encoders.training import check_images
from gpi.io import write_json
from gpi.training import read_checkpoint

__all__ = ["FeaturePCAEncoder", "file_sha256", "frame_windows"]


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def frame_windows(n_frames: int, episode_ends: np.ndarray, window: int) -> np.ndarray:
    """(n_frames, window) frame indices: the last `window` frames of each frame's own
    episode, oldest first, the episode's first frame repeated before its start."""
    ends = np.asarray(episode_ends, dtype=np.int64)
    if ends.size == 0 or ends[-1] != n_frames:
        raise ValueError(f"episode_ends: expected to end at {n_frames} frames, got {ends[-1:]}")
    starts = np.repeat(np.concatenate([[0], ends[:-1]]), np.diff(np.concatenate([[0], ends])))
    t = np.arange(n_frames)
    lags = np.arange(window - 1, -1, -1)
    return np.maximum(t[:, None] - lags[None, :], starts[:, None])


class FeaturePCAEncoder:
    """`embed(windows)`: frames (B, window, 96, 96, 3) → unit latents (B, n_components);
    `frame_features` then `latent` do it in two steps (a runtime keeps the
    descriptors of the last frames instead of recomputing them)."""

    kind = "pca"

    def __init__(self, backbone, window: int = 2, n_components: int = 16, backbone_ref: str = ""):
        if window < 1:
            raise ValueError(f"window: expected >= 1 frames, got {window}")
        if n_components < 1:
            raise ValueError(f"n_components: expected >= 1, got {n_components}")
        self.backbone = backbone  # a PoseEncoder (its `backbone_features`)
        self.window = int(window)
        self.n_components = int(n_components)
        self.backbone_ref = backbone_ref

    @property
    def dim(self) -> int:
        return self.n_components

    def fit(self, images: np.ndarray, episode_ends: np.ndarray, batch: int = 1024):
        """Fit the PCA on every demo frame's window (IncrementalPCA, `batch` windows
        at a time, in order, so the fit is deterministic)."""
        from sklearn.decomposition import IncrementalPCA

        feats = self.features(images)
        windows = frame_windows(feats.shape[0], episode_ends, self.window)
        if windows.shape[0] < self.n_components:
            raise ValueError(
                f"fit: {windows.shape[0]} frames cannot give {self.n_components} components"
            )
        pca = IncrementalPCA(n_components=self.n_components)
        for s in range(0, windows.shape[0], batch):
            chunk = windows[s : s + batch]
            if chunk.shape[0] < self.n_components:  # IncrementalPCA needs ≥ k rows per batch
                chunk = windows[-max(batch, self.n_components) :]
            pca.partial_fit(feats[chunk].reshape(chunk.shape[0], -1))
        self.mean_ = pca.mean_.astype(np.float32)
        self.components_ = pca.components_.astype(np.float32)
        self.explained_variance_ratio_ = pca.explained_variance_ratio_.astype(np.float64)
        self._demo_latents = np.concatenate(
            [
                self._project(feats[w].reshape(w.shape[0], -1))
                for w in np.array_split(windows, max(1, windows.shape[0] // batch))
            ]
        )
        return self

    def features(self, images: np.ndarray, batch: int = 512) -> np.ndarray:
        """Backbone descriptors (N, F) of frames (N, 96, 96, 3)."""
        images = check_images(images)
        images = images[None] if images.ndim == 3 else images
        return np.concatenate(
            [
                self.backbone.backbone_features(images[s : s + batch])
                for s in range(0, images.shape[0], batch)
            ]
        )

    def _project(self, flat: np.ndarray) -> np.ndarray:
        z = (flat - self.mean_) @ self.components_.T
        return (z / np.maximum(np.linalg.norm(z, axis=1, keepdims=True), 1e-12)).astype(np.float32)

    frame_features = features  # per frame, kept by the caller for the next window

    def latent(self, window_features: np.ndarray) -> np.ndarray:
        """Descriptors of windows (B, window, F), oldest first → latents (B, n_components)."""
        f = np.asarray(window_features)
        if f.ndim != 3 or f.shape[1] != self.window:
            raise ValueError(f"window_features: expected (B, {self.window}, F), got {f.shape}")
        return self._project(f.reshape(f.shape[0], -1))

    def embed(self, windows: np.ndarray) -> np.ndarray:
        """Frames (B, window, 96, 96, 3), oldest first → latents (B, n_components)."""
        windows = np.asarray(windows)
        if windows.ndim != 5 or windows.shape[1] != self.window:
            raise ValueError(
                f"windows: expected (B, {self.window}, 96, 96, 3), got {windows.shape}"
            )
        b = windows.shape[0]
        feats = self.features(windows.reshape(b * self.window, *windows.shape[2:]))
        return self.latent(feats.reshape(b, self.window, -1))

    def demo_latents(self) -> np.ndarray:
        """The latents of the frames `fit` saw (no second pass over the images)."""
        return self._demo_latents

    @property
    def nbytes(self) -> int:
        return int(self.backbone.nbytes + self.mean_.nbytes + self.components_.nbytes)

    def to_dict(self) -> dict:
        return {
            "kind": "pca",
            "window": self.window,
            "n_components": self.n_components,
            "backbone": self.backbone_ref,
            "explained_variance": float(np.sum(self.explained_variance_ratio_)),
        }

    def save(self, folder: str | Path, backbone_sha256: str, record: dict | None = None) -> None:
        """pca.npz and config.json (+ `record`: e.g. how long the fit took)."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        tmp = folder / "pca.tmp.npz"
        np.savez(
            tmp,
            mean=self.mean_,
            components=self.components_,
            explained_variance_ratio=self.explained_variance_ratio_,
        )
        tmp.replace(folder / "pca.npz")
        write_json(
            folder / "config.json",
            {**self.to_dict(), "backbone_sha256": backbone_sha256, **(record or {})},
        )

    @classmethod
    def load(cls, folder: str | Path, backbone, backbone_sha256: str) -> FeaturePCAEncoder:
        """From `save`'s folder, with the backbone it was fitted on (checked by sha256)."""
        folder = Path(folder)
        meta = read_checkpoint(folder, "pca")
        if meta.get("backbone_sha256") != backbone_sha256:
            raise ValueError(
                f"{folder}: the PCA was fitted on another backbone "
                f"({meta.get('backbone')!r}, sha256 {str(meta.get('backbone_sha256'))[:12]}…)"
            )
        enc = cls(backbone, meta["window"], meta["n_components"], meta.get("backbone", ""))
        with np.load(folder / "pca.npz", allow_pickle=False) as z:
            enc.mean_ = z["mean"]
            enc.components_ = z["components"]
            enc.explained_variance_ratio_ = z["explained_variance_ratio"]
        return enc
