"""The paper's ALOHA image embedding: a light CNN maps the top camera's image to a
predicted action (the 14 joint targets), and that prediction is the embedding.

Training (the paper's recipe): MSE between the predicted and the demo's action,
Adam 1e-4, validation on held-out episodes. Input: the top image at 120×160 (the
240×320 frames averaged 2×2, at training and at run time alike), scaled to
[−1, 1]; targets: each action dimension standardised by the training episodes'
mean and std (kept in the record; the embedding is the prediction in the
action's units, rad and gripper units, so that it sits beside the joints).

A checkpoint folder holds `model.safetensors`, `config.json` (config, action
statistics, per-epoch log, the embedding-weight selection), `loss.png`, and
`database.safetensors`: the demos' joints, actions, embeddings and episode ends,
which is all the pixel policy needs (no image dataset at run time). Loading
never unpickles. Needs torch and safetensors (the `vision` extra) and h5py.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from gpi.data.aloha import aloha_episode_files, read_aloha
from gpi.data.types import DemoSet
from gpi.encoders.training import CheckpointEncoder, to_signed_tensor
from gpi.io import atomic_path
from gpi.training import episode_split, load_checkpoint, run_training, start_record

__all__ = [
    "AlohaActionConfig",
    "AlohaActionEncoder",
    "DATABASE_FILE",
    "downsample",
    "load_aloha_images",
    "read_embedding_database",
    "train_aloha_action_encoder",
]

FRAME_SHAPE = (240, 320, 3)  # the generated datasets' top camera (the paper's crop size)
INPUT_SHAPE = (120, 160, 3)  # the network's input: frames averaged 2×2
N_ACTION = 14
ARM_JOINTS = [0, 1, 2, 3, 4, 5, 7, 8, 9, 10, 11, 12]  # the 14 less the two grippers
DATABASE_FILE = "database.safetensors"
IMAGE_KEY = "observations/images/top"


@dataclass(frozen=True)
class AlohaActionConfig:
    """The light CNN and its training options."""

    # stride-2 convs, 120×160 → 8×10, no normalisation layers: about 19 s an epoch of
    # 18,000 images on one core here (GroupNorm and twice the widths: 2.5× the time)
    channels: tuple[int, ...] = (8, 16, 32, 32)
    hidden: tuple[int, ...] = (256,)
    epochs: int = 100  # the paper's count; fewer where the CPU does not allow it
    batch_size: int = 64
    lr: float = 1e-4
    val_fraction: float = 0.1  # of the episodes, held out for validation
    seed: int = 0

    def __post_init__(self):
        if not 0 < self.val_fraction < 1:
            raise ValueError(f"val_fraction: expected in (0, 1), got {self.val_fraction!r}")
        if self.epochs < 1:
            raise ValueError(f"epochs: expected >= 1, got {self.epochs}")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["channels"], d["hidden"] = list(self.channels), list(self.hidden)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> AlohaActionConfig:
        d = dict(d)
        d["channels"], d["hidden"] = tuple(d["channels"]), tuple(d["hidden"])
        return cls(**d)


def _build(cfg: AlohaActionConfig):
    from torch import nn

    layers, c_in = [], 3
    for c in cfg.channels:
        layers += [nn.Conv2d(c_in, c, 3, stride=2, padding=1), nn.ReLU()]
        c_in = c
    h, w = INPUT_SHAPE[:2]
    for _ in cfg.channels:
        h, w = (h + 1) // 2, (w + 1) // 2
    # flattened, not pooled: where the cube and the grippers are is the signal
    head, width = [nn.Flatten()], c_in * h * w
    for n in cfg.hidden:
        head += [nn.Linear(width, n), nn.ReLU()]
        width = n
    head.append(nn.Linear(width, N_ACTION))
    return nn.Sequential(*layers, *head)


def downsample(frames: np.ndarray) -> np.ndarray:
    """(…, 240, 320, 3) uint8 frames → (…, 120, 160, 3) uint8, each pixel the mean
    of a 2×2 block (rounded)."""
    frames = np.asarray(frames)
    if frames.dtype != np.uint8 or frames.shape[-3:] != FRAME_SHAPE:
        raise ValueError(f"images: expected (..., 240, 320, 3) uint8 top-camera frames, got "
                         f"{frames.shape} {frames.dtype}")  # fmt: skip
    f = frames.reshape(*frames.shape[:-3], 120, 2, 160, 2, 3)
    # four strided adds in uint16 (6× faster than a reduction over the block axes)
    acc = f[..., 0, :, 0, :].astype(np.uint16)
    acc += f[..., 0, :, 1, :]
    acc += f[..., 1, :, 0, :]
    acc += f[..., 1, :, 1, :]
    acc += 2
    acc >>= 2
    return acc.astype(np.uint8)


def load_aloha_images(path: str | Path):
    """(images uint8 (N, 120, 160, 3), qpos (N, 14), actions (N, 14), episode_ends,
    attrs per episode) of an ALOHA episode folder with top-camera frames; each
    episode is read and downsampled in turn (the full frames never all in memory)."""

    files = aloha_episode_files(path)
    if not files:
        raise ValueError(f"{path}: no episode_<i>.hdf5 files")
    images, qpos, actions, ends, attrs = [], [], [], [], []
    for fp in files:
        ep = read_aloha(fp, image_keys=(IMAGE_KEY,))
        frames = ep.extras[IMAGE_KEY][0]
        if frames.shape[1:] != FRAME_SHAPE:
            raise ValueError(f"{fp}: top frames {frames.shape[1:]}, expected {FRAME_SHAPE} "
                             "(`gpi data generate aloha` without --no-images)")  # fmt: skip
        images.append(downsample(frames))
        qpos.append(ep.observations[0][:, :N_ACTION])
        actions.append(ep.actions[0])
        ends.append(len(frames) + (ends[-1] if ends else 0))
        attrs.append(ep.info["attrs"][0])
    return (np.concatenate(images), np.concatenate(qpos), np.concatenate(actions),
            np.asarray(ends, np.int64), attrs)  # fmt: skip


class AlohaActionEncoder(CheckpointEncoder):
    """A trained action CNN: `embed(images)` → (B, 14) predicted actions (the embedding)."""

    kind = "aloha_action"
    config_class = AlohaActionConfig
    build = staticmethod(_build)

    def __init__(self, config, model, action_mean=None, action_std=None, record=None):
        super().__init__(config, model)
        self.action_mean = np.zeros(N_ACTION) if action_mean is None else np.asarray(action_mean)
        self.action_std = np.ones(N_ACTION) if action_std is None else np.asarray(action_std)
        self.record = dict(record or {})  # config.json: training data, log, selection

    @classmethod
    def load(cls, folder: str | Path) -> AlohaActionEncoder:

        cfg, model, meta = load_checkpoint(folder, cls.kind, cls.config_class, cls.build)
        return cls(cfg, model, meta["action_mean"], meta["action_std"], meta)

    def embed(self, images: np.ndarray) -> np.ndarray:
        """Top-camera images, (B, 240, 320, 3) / (240, 320, 3) frames or (…, 120, 160, 3)
        inputs, uint8 → the predicted actions (B, 14) / (14,), float64."""
        import torch

        images = np.asarray(images)
        if images.shape[-3:] == FRAME_SHAPE:
            images = downsample(images)
        bad_shape = images.shape[-3:] != INPUT_SHAPE or images.ndim not in (3, 4)
        if images.dtype != np.uint8 or bad_shape:
            raise ValueError(f"images: expected uint8 (B, 240, 320, 3) or (B, 120, 160, 3), got "
                             f"{images.shape} {images.dtype}")  # fmt: skip
        single = images.ndim == 3
        with torch.no_grad():
            out = self.model(to_signed_tensor(images[None] if single else images)).numpy()
        pred = out.astype(np.float64) * self.action_std + self.action_mean
        return pred[0] if single else pred


def train_aloha_action_encoder(
    data: str | Path,
    out: str | Path,
    config: AlohaActionConfig | None = None,
    resume: bool = False,
    progress: bool = True,
    task: str | None = None,
    time_budget_s: float | None = None,
) -> dict:
    """Train on an ALOHA image dataset; write `out`/{model.safetensors,
    optimizer.safetensors, config.json, loss.png, database.safetensors}; returns
    config.json's dict. `task` (if given) is checked against the episodes' attribute;
    `time_budget_s` stops training after the epoch that passes it (`run_training`)."""
    import torch

    out = Path(out)
    config, meta = start_record(out, AlohaActionEncoder.kind, config, AlohaActionConfig, resume)
    images, qpos, actions, ends, attrs = load_aloha_images(data)
    tasks = {a.get("task") for a in attrs} - {None}
    if task is not None and tasks and tasks != {task}:
        raise ValueError(f"--data: {data} holds {sorted(tasks)} episodes, not {task!r}")
    torch.manual_seed(config.seed)
    train_idx, val_idx = episode_split(ends, config.val_fraction, config.seed)
    if not resume:
        mean, std = actions[train_idx].mean(0), actions[train_idx].std(0) + 1e-6
        meta["action_mean"], meta["action_std"] = mean.tolist(), std.tolist()
        meta["data"] = {"path": str(data), "task": next(iter(tasks), task),
                        "n_episodes": int(ends.size), "n_images": int(ends[-1]),
                        "seeds": sorted(a["seed"] for a in attrs if "seed" in a)}  # fmt: skip
        of = np.searchsorted(ends, val_idx, side="right")
        meta["val_episodes"] = sorted({int(e) for e in of})
    mean, std = np.asarray(meta["action_mean"]), np.asarray(meta["action_std"])
    targets = ((actions - mean) / std).astype(np.float32)
    model = _build(config)
    opt = torch.optim.Adam(model.parameters(), lr=config.lr)

    def batch_loss(idx):
        return torch.nn.functional.mse_loss(model(to_signed_tensor(images[idx])),
                                            torch.as_tensor(targets[idx]))  # fmt: skip

    def validate():
        pred = _predict(model, images[val_idx]) * std + mean
        err = np.abs(pred - actions[val_idx])[:, ARM_JOINTS]
        return {"val_loss": float(np.mean(((pred - mean) / std - targets[val_idx]) ** 2)),
                "val_joint_error_rad_median": float(np.median(err))}  # fmt: skip

    meta = run_training(
        model, opt, out, meta, train_idx, batch_loss, validate, config=config, resume=resume,
        progress=progress, desc="aloha action CNN", ylabel="MSE (standardised action)",
        time_budget_s=time_budget_s,
    )  # fmt: skip
    # the database: every demo state's embedding, training and validation episodes
    embeddings = _predict(model, images) * std + mean
    write_embedding_database(out, qpos, actions, embeddings, ends)
    return meta


def _predict(model, images: np.ndarray) -> np.ndarray:
    """The model's standardised outputs (N, 14), float64, in batches of 256."""
    import torch

    with torch.no_grad():
        parts = [
            model(to_signed_tensor(images[s : s + 256])).numpy() for s in range(0, len(images), 256)
        ]
    return np.concatenate(parts).astype(np.float64)


def write_embedding_database(out: Path, qpos, actions, embeddings, ends) -> Path:
    """`out`/database.safetensors (float32 arrays and int64 episode ends), atomically."""
    import torch
    from safetensors.torch import save_file

    tensors = {
        "qpos": torch.as_tensor(np.asarray(qpos, np.float32)),
        "action": torch.as_tensor(np.asarray(actions, np.float32)),
        "embedding": torch.as_tensor(np.asarray(embeddings, np.float32)),
        "episode_ends": torch.as_tensor(np.asarray(ends, np.int64)),
    }
    path = Path(out) / DATABASE_FILE
    with atomic_path(path) as tmp:
        save_file(tensors, str(tmp))
    return path


def read_embedding_database(folder: str | Path):
    """A `DemoSet` of states [qpos (14), embedding (14)] and absolute joint-target
    actions, from a checkpoint folder's database.safetensors."""
    from safetensors.numpy import load_file

    path = Path(folder) / DATABASE_FILE
    if not path.exists():
        raise ValueError(f"{folder}: no {DATABASE_FILE} (train with `gpi train encoder aloha`)")
    t = load_file(str(path))
    missing = {"qpos", "action", "embedding", "episode_ends"} - set(t)
    if missing:
        raise ValueError(f"{path}: missing {sorted(missing)}")
    states = np.hstack([t["qpos"], t["embedding"]]).astype(np.float64)
    actions = t["action"].astype(np.float64)
    ends = t["episode_ends"].astype(np.int64)
    if ends.size == 0 or ends[-1] != len(states) or np.any(np.diff(np.r_[0, ends]) <= 0):
        raise ValueError(f"{path}: episode_ends {ends[:5]}… do not split {len(states)} states")
    cuts = np.r_[0, ends]
    return DemoSet(
        observations=[states[a:b] for a, b in zip(cuts[:-1], cuts[1:])],
        actions=[actions[a:b] for a, b in zip(cuts[:-1], cuts[1:])],
        format="aloha-embedding", path=str(path), info={"attrs": []},
    )  # fmt: skip
