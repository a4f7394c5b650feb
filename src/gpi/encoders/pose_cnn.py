"""Learned pose head (appendix C.2): image → block (x, y, θ), trained on the demos.

Two configurations of one model: a light CNN (the default, trains on a
2-core CPU in minutes) and the paper's ResNet-18 with GroupNorm + MLP
[512, 256, 128] (needs a GPU to train in reasonable time). Targets are
(x/256 − 1, y/256 − 1, cos θ, sin θ), so the angle wraps; MSE loss, Adam.
Images are normalised the same way at train and run time ((v/255 − 0.5)/0.5).

Checkpoints are safetensors + JSON (config, epoch, losses): loading never
unpickles. Needs the `vision` extra (torch, safetensors).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from gpi.encoders.training import (
    CheckpointEncoder,
    check_images,
    load_pusht_images,
    to_signed_tensor,
)
from gpi.training import episode_split, run_training, start_record

__all__ = ["PoseConfig", "PoseEncoder", "train_pose_encoder"]

WORKSPACE = 512.0
ARCHS = ("light", "keypoints", "resnet18")


@dataclass(frozen=True)
class PoseConfig:
    """One pose encoder: architecture and training options."""

    arch: str = "light"  # "light" | "keypoints" | "resnet18"
    channels: tuple[int, ...] = (32, 64, 128, 128)  # light: stride-2 conv widths
    hidden: tuple[int, ...] = (256, 128)  # the MLP head (the paper: 512, 256, 128)
    epochs: int = 8
    batch_size: int = 64
    lr: float = 1e-3
    val_fraction: float = 0.1  # of the episodes, held out for validation
    seed: int = 0

    def __post_init__(self):
        if self.arch not in ARCHS:
            raise ValueError(f"arch: expected one of {ARCHS}, got {self.arch!r}")
        if not 0 < self.val_fraction < 1:
            raise ValueError(f"val_fraction: expected in (0, 1), got {self.val_fraction!r}")

    @classmethod
    def keypoints(cls) -> PoseConfig:
        """Spatial soft-argmax head: 3 convs at 48×48 give 16 heatmaps whose expected
        positions (32 numbers) an MLP maps to the pose."""
        return cls(arch="keypoints", channels=(32, 32, 16), hidden=(128, 128))

    @classmethod
    def paper(cls) -> PoseConfig:
        """The paper's configuration: ResNet-18 (GroupNorm), MLP [512, 256, 128, 3],
        200 epochs, Adam 1e-3 (about 11 ms per image forward on this CPU)."""
        return cls(arch="resnet18", hidden=(512, 256, 128), epochs=200)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["channels"], d["hidden"] = list(self.channels), list(self.hidden)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> PoseConfig:
        d = dict(d)
        d["channels"], d["hidden"] = tuple(d["channels"]), tuple(d["hidden"])
        return cls(**d)


def _build(cfg: PoseConfig):
    import torch
    from torch import nn

    def norm(c):
        return nn.GroupNorm(min(8, c), c)

    if cfg.arch == "keypoints":

        class SpatialSoftArgmax(nn.Module):
            """Each channel's heatmap → its expected (x, y) in [−1, 1]: positions
            come out as coordinates, not as weights on a flattened map."""

            def __init__(self, side: int):
                super().__init__()
                g = torch.linspace(-1.0, 1.0, side)
                self.register_buffer("gx", g.repeat(side))
                self.register_buffer("gy", g.repeat_interleave(side))
                self.log_temp = nn.Parameter(torch.zeros(1))

            def forward(self, h):
                b, c = h.shape[:2]
                p = torch.softmax(h.reshape(b, c, -1) * self.log_temp.exp(), dim=-1)
                return torch.cat([p @ self.gx, p @ self.gy], dim=1)

        c1, c2, k = cfg.channels[0], cfg.channels[1], cfg.channels[-1]
        features = nn.Sequential(
            nn.Conv2d(3, c1, 5, stride=2, padding=2),  # 96 → 48
            norm(c1),
            nn.ReLU(),
            nn.Conv2d(c1, c2, 3, padding=1),
            norm(c2),
            nn.ReLU(),
            nn.Conv2d(c2, k, 3, padding=1),  # k heatmaps, 48 × 48
            SpatialSoftArgmax(48),
        )
        width = 2 * k
    elif cfg.arch == "light":
        layers, c_in = [], 3
        for c in cfg.channels:
            layers += [nn.Conv2d(c_in, c, 3, stride=2, padding=1), norm(c), nn.ReLU()]
            c_in = c
        side = 96 // 2 ** len(cfg.channels)
        features = nn.Sequential(*layers, nn.Flatten())  # keeps where things are
        width = c_in * side * side
    else:

        class Basic(nn.Module):
            def __init__(self, c_in, c, stride):
                super().__init__()
                self.a = nn.Sequential(
                    nn.Conv2d(c_in, c, 3, stride, 1, bias=False),
                    norm(c),
                    nn.ReLU(),
                    nn.Conv2d(c, c, 3, 1, 1, bias=False),
                    norm(c),
                )
                self.skip = (
                    nn.Sequential(nn.Conv2d(c_in, c, 1, stride, bias=False), norm(c))
                    if stride != 1 or c_in != c
                    else nn.Identity()
                )

            def forward(self, x):
                return torch.relu(self.a(x) + self.skip(x))

        blocks, c_in = [], 64
        for c, stride in ((64, 1), (128, 2), (256, 2), (512, 2)):
            blocks += [Basic(c_in, c, stride), Basic(c, c, 1)]
            c_in = c
        features = nn.Sequential(
            nn.Conv2d(3, 64, 7, 2, 3, bias=False),
            norm(64),
            nn.ReLU(),
            nn.MaxPool2d(3, 2, 1),
            *blocks,
            nn.AdaptiveAvgPool2d(1),
            nn.Flatten(),
        )
        width = 512
    head, w = [], width
    for h in cfg.hidden:
        head += [nn.Linear(w, h), nn.ReLU()]
        w = h
    head.append(nn.Linear(w, 4))
    return nn.Sequential(features, *head)


def _targets(poses: np.ndarray) -> np.ndarray:
    p = np.asarray(poses, dtype=np.float64)
    return np.stack(
        [p[:, 0] / 256.0 - 1.0, p[:, 1] / 256.0 - 1.0, np.cos(p[:, 2]), np.sin(p[:, 2])], axis=1
    ).astype(np.float32)


class PoseEncoder(CheckpointEncoder):
    """A trained pose head: `predict(images)` → (B, 3) block [x, y, θ]."""

    kind = "pose"
    config_class = PoseConfig
    build = staticmethod(_build)

    def predict(self, images: np.ndarray) -> np.ndarray:
        import torch

        images = check_images(images)
        single = images.ndim == 3
        with torch.no_grad():
            out = self.model(to_signed_tensor(images[None] if single else images)).numpy()
        pose = np.stack(
            [
                (out[:, 0] + 1.0) * 256.0,
                (out[:, 1] + 1.0) * 256.0,
                np.arctan2(out[:, 3], out[:, 2]),
            ],
            axis=1,
        ).astype(np.float64)
        return pose[0] if single else pose

    def backbone_features(self, images: np.ndarray) -> np.ndarray:
        """The backbone's output (B, F) float32, before the MLP head: the frozen
        features of the PCA encoder (appendix C.3)."""
        import torch

        images = check_images(images)
        images = images[None] if images.ndim == 3 else images
        with torch.no_grad():
            return self.model[0](to_signed_tensor(images)).numpy()


def train_pose_encoder(
    data: str | Path,
    out: str | Path,
    config: PoseConfig | None = None,
    resume: bool = False,
    progress: bool = True,
    extra: tuple[np.ndarray, np.ndarray] | None = None,
    extra_source: str = "",
) -> dict:
    """Train on the demos' images and states; write `out`/{model.safetensors,
    optimizer.safetensors, config.json, loss.png}; returns config.json's dict.

    `extra` (images, poses): more labelled images for training (e.g. env
    renders of random states, which cover the states the demos never show);
    validation stays on the held-out demo episodes. With `resume`, training
    continues from `out` (same config, same extra images) to `epochs`.
    """
    import torch

    out = Path(out)
    config, meta = start_record(out, "pose", config, PoseConfig, resume)
    torch.manual_seed(config.seed)
    images, poses, _, ends = load_pusht_images(data)
    train_idx, val_idx = episode_split(ends, config.val_fraction, config.seed)
    if extra is not None:  # appended after the demos, training only
        ex_images, ex_poses = extra
        if ex_images.shape[1:] != images.shape[1:] or ex_poses.shape != (ex_images.shape[0], 3):
            raise ValueError(
                f"extra: expected images (M, {images.shape[1]}, {images.shape[2]}, 3) and poses "
                f"(M, 3), got {ex_images.shape} and {ex_poses.shape}"
            )
        train_idx = np.concatenate([train_idx, images.shape[0] + np.arange(ex_images.shape[0])])
        images = np.concatenate([images, np.asarray(ex_images, np.uint8)])
        poses = np.concatenate([poses, np.asarray(ex_poses, np.float64)])
        meta["extra_images"] = {"count": int(ex_images.shape[0]), "source": extra_source}
    targets = _targets(poses)
    model = _build(config)
    opt = torch.optim.Adam(model.parameters(), lr=config.lr)

    def batch_loss(idx):
        x, y = to_signed_tensor(images[idx]), torch.as_tensor(targets[idx])
        return torch.nn.functional.mse_loss(model(x), y)

    return run_training(
        model,
        opt,
        out,
        meta,
        train_idx,
        batch_loss,
        lambda: _validate(model, images, poses, targets, val_idx),
        config=config,
        resume=resume,
        progress=progress,
        desc="pose",
        ylabel="MSE (x, y, cos θ, sin θ)",
    )


def _validate(model, images, poses, targets, idx) -> dict:
    preds = [
        model(to_signed_tensor(images[idx[s : s + 256]])).numpy() for s in range(0, idx.size, 256)
    ]
    p = np.concatenate(preds)
    loss = float(np.mean((p - targets[idx]) ** 2))
    pos = np.linalg.norm((p[:, :2] + 1.0) * 256.0 - poses[idx, :2], axis=1)
    ang = np.abs(np.mod(np.arctan2(p[:, 3], p[:, 2]) - poses[idx, 2] + np.pi, 2 * np.pi) - np.pi)
    return {
        "val_loss": loss,
        "val_position_error_px_median": float(np.median(pos)),
        "val_angle_error_deg_median": float(np.degrees(np.median(ang))),
    }
