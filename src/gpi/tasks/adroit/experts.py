"""The DAPG expert policies (shipped with gpi as plain arrays, `gpi/data/adroit/`) and the
expert as a controller under the evaluation harness."""

from __future__ import annotations

import json

import numpy as np

from gpi.control import ControllerBase
from gpi.tasks.adroit.env import _check_task

__all__ = ["ExpertController", "ExpertPolicy"]

NOISE = ("sampled", "mean")


class ExpertPolicy:
    """A DAPG expert: a tanh MLP with input and output affine maps and a Gaussian head.

    mean = (tanh(tanh(x̂ W0ᵀ + b0) W1ᵀ + b1) W2ᵀ + b2) · out_scale + out_shift,
    x̂ = (obs − in_shift) / (in_scale + 1e-8); sampled = mean + exp(log_std_val)·N(0, I).
    """

    def __init__(self, arrays: dict[str, np.ndarray], meta: dict | None = None):
        need = (
            "W0",
            "b0",
            "W1",
            "b1",
            "W2",
            "b2",
            "in_shift",
            "in_scale",
            "out_shift",
            "out_scale",
            "log_std_val",
        )
        missing = [k for k in need if k not in arrays]
        if missing:
            raise ValueError(f"expert policy: missing arrays {missing}")
        try:
            self.a = {k: np.asarray(arrays[k], dtype=np.float32) for k in need}
        except (TypeError, ValueError) as exc:
            raise ValueError(f"expert policy: arrays are not numeric ({exc})") from None
        bad = [k for k, v in self.a.items() if not np.all(np.isfinite(v))]
        if bad:
            raise ValueError(f"expert policy: arrays {bad} contain NaN or inf")
        self._check_shapes()
        self.meta = meta or {}
        self.obs_dim = int(self.a["W0"].shape[1])
        self.act_dim = int(self.a["W2"].shape[0])

    def _check_shapes(self) -> None:
        """The layers must chain: W0 (h0, n), W1 (h1, h0), W2 (m, h1), biases and
        affine maps of the matching sizes; the message names the first mismatch."""
        a = self.a
        for k in ("W0", "W1", "W2"):
            if a[k].ndim != 2:
                raise ValueError(f"expert policy: {k} must be 2-D [out, in], got {a[k].shape}")
        n, m = a["W0"].shape[1], a["W2"].shape[0]
        want = {
            "W1": (a["W1"].shape[0], a["W0"].shape[0]),
            "W2": (m, a["W1"].shape[0]),
            "b0": (a["W0"].shape[0],),
            "b1": (a["W1"].shape[0],),
            "b2": (m,),
            "in_shift": (n,),
            "in_scale": (n,),
            "out_shift": (m,),
            "out_scale": (m,),
            "log_std_val": (m,),
        }
        for k, shape in want.items():
            if a[k].shape != shape:
                raise ValueError(
                    f"expert policy: {k} has shape {a[k].shape}, expected {shape} "
                    f"(W0 {a['W0'].shape}, W1 {a['W1'].shape}, W2 {a['W2'].shape})"
                )

    @classmethod
    def from_file(cls, path, meta: dict | None = None) -> ExpertPolicy:
        """An expert from a plain `.npz` (the arrays of the README; no pickle):
        a path or an open binary file."""
        import zipfile

        try:
            with np.load(path, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
        except FileNotFoundError:
            raise ValueError(f"{path}: no such expert policy file") from None
        except (ValueError, OSError, zipfile.BadZipFile, EOFError) as exc:
            raise ValueError(f"{path}: not a readable .npz expert policy ({exc})") from None
        try:
            return cls(arrays, meta)
        except ValueError as exc:
            raise ValueError(f"{path}: {exc}") from None

    @classmethod
    def load(cls, task: str) -> ExpertPolicy:
        """The expert shipped with gpi for `task` (plain npz, loaded without pickle)."""
        from importlib import resources

        _check_task(task)
        root = resources.files("gpi.data").joinpath("adroit")
        meta = json.loads(root.joinpath(f"{task}_policy.json").read_text())
        with root.joinpath(f"{task}_policy.npz").open("rb") as f:
            return cls.from_file(f, meta)

    def mean_action(self, obs: np.ndarray) -> np.ndarray:
        a = self.a
        obs = np.asarray(obs, dtype=np.float32)
        if obs.shape[-1] != self.obs_dim:
            raise ValueError(f"obs: expected (..., {self.obs_dim}), got {obs.shape}")
        x = (obs - a["in_shift"]) / (a["in_scale"] + 1e-8)
        x = np.tanh(x @ a["W0"].T + a["b0"])
        x = np.tanh(x @ a["W1"].T + a["b1"])
        return (x @ a["W2"].T + a["b2"]) * a["out_scale"] + a["out_shift"]

    def act(self, obs: np.ndarray, noise: str = "sampled", rng=None) -> np.ndarray:
        if noise not in NOISE:
            raise ValueError(f"noise: expected one of {NOISE}, got {noise!r}")
        mean = self.mean_action(obs).astype(np.float64)
        if noise == "mean":
            return mean
        rng = rng if rng is not None else np.random.default_rng()
        return mean + np.exp(self.a["log_std_val"]) * rng.standard_normal(mean.shape)


class ExpertController(ControllerBase):
    """The DAPG expert as a policy under the same harness (its mean action)."""

    def __init__(self, task: str):
        super().__init__()
        self.task = task
        self.expert = ExpertPolicy.load(task)

    def act(self, obs: np.ndarray) -> np.ndarray:
        """The expert's mean action for (obs_dim,) or (B, obs_dim) observations."""
        return np.clip(self.expert.mean_action(obs).astype(np.float64), -1.0, 1.0)

    @property
    def nbytes(self) -> int:
        return int(sum(v.nbytes for v in self.expert.a.values()))

    def to_dict(self) -> dict:
        return {"name": "expert", "adroit_task": self.task, "noise": "mean"}
