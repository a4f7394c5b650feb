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

import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from gpi.io import write_json

__all__ = ["PoseConfig", "PoseEncoder", "train_pose_encoder", "load_pusht_images"]

WORKSPACE = 512.0


@dataclass(frozen=True)
class PoseConfig:
    """One pose encoder: architecture and training options."""

    arch: str = "light"  # "light" | "resnet18"
    channels: tuple[int, ...] = (32, 64, 128, 128)  # light: stride-2 conv widths
    hidden: tuple[int, ...] = (256, 128)  # the MLP head (the paper: 512, 256, 128)
    epochs: int = 8
    batch_size: int = 64
    lr: float = 1e-3
    val_fraction: float = 0.1  # of the episodes, held out for validation
    seed: int = 0

    def __post_init__(self):
        if self.arch not in ("light", "resnet18"):
            raise ValueError(f"arch: expected 'light' or 'resnet18', got {self.arch!r}")
        if not 0 < self.val_fraction < 1:
            raise ValueError(f"val_fraction: expected in (0, 1), got {self.val_fraction!r}")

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

    if cfg.arch == "light":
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


def _normalise(images: np.ndarray):
    """uint8/float (B, H, W, 3) 0..255 → float tensor (B, 3, H, W) in [−1, 1]."""
    import torch

    x = torch.as_tensor(np.ascontiguousarray(images), dtype=torch.float32)
    return (x.permute(0, 3, 1, 2) / 255.0 - 0.5) / 0.5


def _targets(poses: np.ndarray) -> np.ndarray:
    p = np.asarray(poses, dtype=np.float64)
    return np.stack(
        [p[:, 0] / 256.0 - 1.0, p[:, 1] / 256.0 - 1.0, np.cos(p[:, 2]), np.sin(p[:, 2])], axis=1
    ).astype(np.float32)


class PoseEncoder:
    """A trained pose head: `predict(images)` → (B, 3) block [x, y, θ]."""

    def __init__(self, config: PoseConfig, model):
        self.config = config
        self.model = model.eval()

    def predict(self, images: np.ndarray) -> np.ndarray:
        import torch

        images = np.asarray(images)
        single = images.ndim == 3
        with torch.no_grad():
            out = self.model(_normalise(images[None] if single else images)).numpy()
        pose = np.stack(
            [
                (out[:, 0] + 1.0) * 256.0,
                (out[:, 1] + 1.0) * 256.0,
                np.arctan2(out[:, 3], out[:, 2]),
            ],
            axis=1,
        ).astype(np.float64)
        return pose[0] if single else pose

    @property
    def nbytes(self) -> int:
        return int(sum(p.numel() * p.element_size() for p in self.model.parameters()))

    def to_dict(self) -> dict:
        return {"kind": "pose", "config": self.config.to_dict()}

    @classmethod
    def load(cls, folder: str | Path) -> PoseEncoder:
        """From a folder written by `train_pose_encoder` (safetensors + JSON)."""
        import torch
        from safetensors.torch import load_file

        folder = Path(folder)
        meta_path = folder / "config.json"
        if not meta_path.exists():
            raise ValueError(f"{folder}: no config.json (not a pose encoder checkpoint)")
        meta = json.loads(meta_path.read_text())
        if meta.get("kind") != "pose":
            raise ValueError(f"{folder}: checkpoint kind {meta.get('kind')!r}, expected 'pose'")
        cfg = PoseConfig.from_dict(meta["config"])
        model = _build(cfg)
        model.load_state_dict(load_file(str(folder / "model.safetensors")))
        torch.set_num_threads(1)  # one policy step at a time: no thread start-up per call
        return cls(cfg, model)


def load_pusht_images(path: str | Path):
    """(images uint8 (N, 96, 96, 3), block poses (N, 3), episode_ends) of the PushT
    replay buffer at `path` (the download, or ../shared/data/pusht)."""
    from gpi.data.replay import read_replay_buffer

    buf = read_replay_buffer(path, keys=("img", "state"))
    images = np.clip(np.rint(buf.data["img"]), 0, 255).astype(np.uint8)
    return images, buf.data["state"][:, 2:5].astype(np.float64), buf.episode_ends


def _split(ends: np.ndarray, cfg: PoseConfig):
    """Train / validation state indices, split by episode (seeded)."""
    starts = np.concatenate([[0], ends[:-1]])
    rng = np.random.default_rng(cfg.seed)
    n_val = max(1, int(round(cfg.val_fraction * ends.size)))
    val_eps = np.zeros(ends.size, bool)
    val_eps[rng.choice(ends.size, n_val, replace=False)] = True
    of = np.repeat(np.arange(ends.size), ends - starts)
    return np.flatnonzero(~val_eps[of]), np.flatnonzero(val_eps[of])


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
    from safetensors.torch import load_file, save_file

    out = Path(out)
    meta_path = out / "config.json"
    if resume:
        if not meta_path.exists():
            raise ValueError(f"--resume: {out} has no checkpoint to resume from")
        meta = json.loads(meta_path.read_text())
        saved = PoseConfig.from_dict(meta["config"])
        config = (
            saved if config is None else PoseConfig(**{**asdict(saved), "epochs": config.epochs})
        )
    else:
        config = config or PoseConfig()
        meta = {"kind": "pose", "config": config.to_dict(), "epoch": 0, "history": []}
    torch.manual_seed(config.seed)
    images, poses, ends = load_pusht_images(data)
    train_idx, val_idx = _split(ends, config)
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
    if resume:
        model.load_state_dict(load_file(str(out / "model.safetensors")))
        state = load_file(str(out / "optimizer.safetensors"))
        opt_state = opt.state_dict()
        for i, p in enumerate(opt_state["param_groups"][0]["params"]):
            opt_state["state"][p] = {
                "step": state[f"{i}.step"],
                "exp_avg": state[f"{i}.exp_avg"],
                "exp_avg_sq": state[f"{i}.exp_avg_sq"],
            }
        opt.load_state_dict(opt_state)
    rng = np.random.default_rng(config.seed + int(meta["epoch"]))
    out.mkdir(parents=True, exist_ok=True)
    bar = None
    if progress:
        from tqdm import tqdm

        n_batches = math.ceil(train_idx.size / config.batch_size)
        bar = tqdm(total=(config.epochs - meta["epoch"]) * n_batches, desc="pose", unit="batch")
    t0 = time.perf_counter()
    for epoch in range(int(meta["epoch"]), config.epochs):
        model.train()
        order = rng.permutation(train_idx)
        total, seen = 0.0, 0
        for s in range(0, order.size, config.batch_size):
            idx = np.sort(order[s : s + config.batch_size])
            x, y = _normalise(images[idx]), torch.as_tensor(targets[idx])
            loss = torch.nn.functional.mse_loss(model(x), y)
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss.detach()) * idx.size
            seen += idx.size
            if bar is not None:
                bar.update(1)
                bar.set_postfix(loss=f"{total / seen:.4f}")
        val = _validate(model, images, poses, targets, val_idx)
        meta["history"].append({"epoch": epoch + 1, "train_loss": total / seen, **val})
        meta["epoch"] = epoch + 1
        meta["train_seconds"] = meta.get("train_seconds", 0.0) + time.perf_counter() - t0
        t0 = time.perf_counter()
        _save(out, model, opt, meta, save_file)
    if bar is not None:
        bar.close()
    return meta


def _validate(model, images, poses, targets, idx) -> dict:
    import torch

    model.eval()
    preds = []
    with torch.no_grad():
        for s in range(0, idx.size, 256):
            preds.append(model(_normalise(images[idx[s : s + 256]])).numpy())
    model.train()
    p = np.concatenate(preds)
    loss = float(np.mean((p - targets[idx]) ** 2))
    pos = np.linalg.norm((p[:, :2] + 1.0) * 256.0 - poses[idx, :2], axis=1)
    ang = np.abs(np.mod(np.arctan2(p[:, 3], p[:, 2]) - poses[idx, 2] + np.pi, 2 * np.pi) - np.pi)
    return {
        "val_loss": loss,
        "val_position_error_px_median": float(np.median(pos)),
        "val_angle_error_deg_median": float(np.degrees(np.median(ang))),
    }


def _save(out: Path, model, opt, meta: dict, save_file) -> None:
    """Weights, optimizer moments and the JSON record, each written then renamed."""
    import os

    tmp = out / "model.safetensors.tmp"
    save_file({k: v.contiguous() for k, v in model.state_dict().items()}, str(tmp))
    os.replace(tmp, out / "model.safetensors")
    state = {}
    for i, s in enumerate(opt.state_dict()["state"].values()):
        state[f"{i}.step"] = _step_tensor(s["step"])
        state[f"{i}.exp_avg"] = s["exp_avg"].contiguous()
        state[f"{i}.exp_avg_sq"] = s["exp_avg_sq"].contiguous()
    tmp = out / "optimizer.safetensors.tmp"
    save_file(state, str(tmp))
    os.replace(tmp, out / "optimizer.safetensors")
    write_json(out / "config.json", meta)
    _plot(out / "loss.png", meta["history"])


def _step_tensor(v):
    """Adam's step count as a 1-element tensor (safetensors stores tensors only)."""
    import torch

    return v.detach().clone().reshape(1) if torch.is_tensor(v) else torch.tensor([float(v)])


def _plot(path: Path, history: list[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ep = [h["epoch"] for h in history]
    fig, ax = plt.subplots(figsize=(5, 3.2))
    ax.plot(ep, [h["train_loss"] for h in history], "o-", label="train")
    ax.plot(ep, [h["val_loss"] for h in history], "s-", label="validation (held-out episodes)")
    ax.set_xlabel("epoch")
    ax.set_ylabel("MSE (x, y, cos θ, sin θ)")
    ax.set_yscale("log")
    ax.legend()
    fig.tight_layout()
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=100)
    plt.close(fig)
    tmp.replace(path)
