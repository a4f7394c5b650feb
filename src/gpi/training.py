"""Training loops for the project's torch models (encoders, baselines): one loop.

A held-out validation split by episode, a tqdm bar with the running loss, one
record per epoch (train and validation numbers, seconds), and after every
epoch a checkpoint written then renamed: `model.safetensors`,
`optimizer.safetensors` (Adam's moments, for `resume`), `config.json` (kind,
config, epoch, history) and `loss.png`. Loading never unpickles. Needs torch
and safetensors.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from gpi.io import write_json

__all__ = [
    "episode_split",
    "load_checkpoint",
    "read_checkpoint",
    "resumed_checkpoint",
    "run_training",
    "start_record",
]


def episode_split(ends: np.ndarray, val_fraction: float, seed: int):
    """Train / validation state indices, whole episodes held out (seeded)."""
    starts = np.concatenate([[0], ends[:-1]])
    rng = np.random.default_rng(seed)
    n_val = max(1, int(round(val_fraction * ends.size)))
    val_eps = np.zeros(ends.size, bool)
    val_eps[rng.choice(ends.size, n_val, replace=False)] = True
    of = np.repeat(np.arange(ends.size), ends - starts)
    return np.flatnonzero(~val_eps[of]), np.flatnonzero(val_eps[of])


def read_checkpoint(folder: str | Path, kind: str) -> dict:
    """config.json of an encoder checkpoint folder, checked to be of `kind`."""
    folder = Path(folder)
    meta_path = folder / "config.json"
    if not meta_path.exists():
        raise ValueError(f"{folder}: no config.json (not a {kind} encoder checkpoint)")
    meta = json.loads(meta_path.read_text())
    if meta.get("kind") != kind:
        raise ValueError(f"{folder}: checkpoint kind {meta.get('kind')!r}, expected {kind!r}")
    return meta


def load_checkpoint(folder: str | Path, kind: str, config_type, build):
    """(config, model, record) of a checkpoint folder of `kind`: the config read
    back as `config_type`, `build(config)` given the saved weights (safetensors,
    no pickle), in eval mode; torch then runs on one thread, as a policy steps
    one query at a time (no thread start-up per call)."""
    import torch
    from safetensors.torch import load_file

    meta = read_checkpoint(folder, kind)
    config = config_type.from_dict(meta["config"])
    model = build(config)
    model.load_state_dict(load_file(str(Path(folder) / "model.safetensors")))
    torch.set_num_threads(1)
    return config, model.eval(), meta


def resumed_checkpoint(out: Path, kind: str) -> dict:
    """config.json of the checkpoint that `--resume` continues."""
    if not (out / "config.json").exists():
        raise ValueError(f"--resume: {out} has no checkpoint to resume from")
    return read_checkpoint(out, kind)


def start_record(out: Path, kind: str, config, config_type, resume: bool):
    """(config, record) to train with: a fresh record for `config` (default
    `config_type()`), or with `resume` the one in `out`, its config kept but for
    the number of epochs `config` asks for."""
    from dataclasses import asdict

    if resume:
        meta = resumed_checkpoint(out, kind)
        saved = config_type.from_dict(meta["config"])
        if config is not None:
            saved = config_type(**{**asdict(saved), "epochs": config.epochs})
        return saved, meta
    out = Path(out)
    if (out / "config.json").exists() or (out / "model.safetensors").exists():
        # a fresh training would overwrite a checkpoint someone trained for minutes
        raise ValueError(f"--out {out}: holds a checkpoint; --resume continues it, or "
                         "choose a new folder")  # fmt: skip
    config = config or config_type()
    return config, {"kind": kind, "config": config.to_dict(), "epoch": 0, "history": []}


def run_training(
    model,
    opt,
    out: Path,
    meta: dict,
    train_idx: np.ndarray,
    batch_loss: Callable[[np.ndarray], object],
    validate: Callable[[], dict],
    *,
    config,
    resume: bool,
    progress: bool,
    desc: str,
    ylabel: str,
    after_step: Callable[[], None] | None = None,
    time_budget_s: float | None = None,
) -> dict:
    """Train `model` with `opt` from epoch meta["epoch"] to `config.epochs`, in
    batches of `config.batch_size`, shuffled from `config.seed`.

    `batch_loss(idx)` returns the loss tensor of the sorted batch `idx` (of
    train_idx); `validate()` returns the epoch's validation numbers;
    `after_step()` runs after each optimizer step (an EMA, a learning-rate
    schedule). With `resume`, weights and Adam's moments are read from `out`.
    With `time_budget_s`, training stops after the first epoch that ends past the
    budget (this call's time), and the record says so (`stopped`).
    """
    import torch
    from safetensors.torch import load_file

    if resume:
        model.load_state_dict(load_file(str(out / "model.safetensors")))
        _load_optimizer(opt, out / "optimizer.safetensors")
    if int(meta["epoch"]) == 0 and "initial" not in meta:  # where the loss curve starts
        model.eval()
        with torch.no_grad():
            meta["initial"] = validate()
    epochs, batch_size = config.epochs, config.batch_size
    rng = np.random.default_rng(config.seed + int(meta["epoch"]))
    out.mkdir(parents=True, exist_ok=True)
    bar = None
    if progress:
        from tqdm import tqdm

        n_batches = math.ceil(train_idx.size / batch_size)
        bar = tqdm(total=(epochs - meta["epoch"]) * n_batches, desc=desc, unit="batch")
    meta.pop("stopped", None)  # a resumed run's own stop, if any, is recorded afresh
    t0 = start = time.perf_counter()
    for epoch in range(int(meta["epoch"]), epochs):
        model.train()
        order = rng.permutation(train_idx)
        total, seen = 0.0, 0
        for s in range(0, order.size, batch_size):
            idx = np.sort(order[s : s + batch_size])
            loss = batch_loss(idx)
            opt.zero_grad()
            loss.backward()
            opt.step()
            if after_step is not None:
                after_step()
            total += float(loss.detach()) * idx.size
            seen += idx.size
            if bar is not None:
                bar.update(1)
                bar.set_postfix(loss=f"{total / seen:.4f}")
        model.eval()
        with torch.no_grad():
            val = validate()
        meta["history"].append({"epoch": epoch + 1, "train_loss": total / seen, **val})
        meta["epoch"] = epoch + 1
        meta["train_seconds"] = meta.get("train_seconds", 0.0) + time.perf_counter() - t0
        t0 = time.perf_counter()
        if time_budget_s is not None and time.perf_counter() - start > time_budget_s:
            if epoch + 1 < epochs:
                meta["stopped"] = (f"time budget of {time_budget_s:.0f} s reached after epoch "
                                   f"{epoch + 1} of {epochs}")  # fmt: skip
            _save(out, model, opt, meta, ylabel)
            break
        _save(out, model, opt, meta, ylabel)
    if bar is not None:
        bar.close()
    model.eval()
    return meta


def _load_optimizer(opt, path: Path) -> None:
    from safetensors.torch import load_file

    if not path.exists():
        raise ValueError(f"--resume: {path} is missing (the optimizer state is needed)")
    state = load_file(str(path))
    opt_state = opt.state_dict()
    for i, p in enumerate(opt_state["param_groups"][0]["params"]):
        opt_state["state"][p] = {
            "step": state[f"{i}.step"],
            "exp_avg": state[f"{i}.exp_avg"],
            "exp_avg_sq": state[f"{i}.exp_avg_sq"],
        }
    opt.load_state_dict(opt_state)


def _save(out: Path, model, opt, meta: dict, ylabel: str) -> None:
    """Weights, optimizer moments and the JSON record, each written then renamed."""
    from safetensors.torch import save_file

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
    _plot(out / "loss.png", meta["history"], ylabel)


def _step_tensor(v):
    """Adam's step count as a 1-element tensor (safetensors stores tensors only)."""
    import torch

    return v.detach().clone().reshape(1) if torch.is_tensor(v) else torch.tensor([float(v)])


def _plot(path: Path, history: list[dict], ylabel: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ep = [h["epoch"] for h in history]
    fig, ax = plt.subplots(figsize=(5, 3.2))
    ax.plot(ep, [h["train_loss"] for h in history], "o-", label="train")
    ax.plot(ep, [h["val_loss"] for h in history], "s-", label="validation (held-out episodes)")
    ax.set_xlabel("epoch")
    ax.set_ylabel(ylabel)
    ax.set_yscale("log")
    ax.legend()
    fig.tight_layout()
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=100)
    plt.close(fig)
    tmp.replace(path)
