"""PushT from pixels through a latent embedding (VAE, frozen features + PCA).

The state is [agent_x, agent_y, z] with z the encoder's latent of the last
frames. The distance is w_agent·‖Δp_a‖/512 (robot: it shapes the
attraction) + w_latent·(1 − cos(z, z')) (env: it only ranks demos), so the
flows are the state policy's, in the absolute frame (the latent gives no
block frame). Metric learning stays in the encoder; policy synthesis is
`GPIPolicy` unchanged.

The demos' latents are computed once and stored beside the encoder, in
`latents.npz` (latents, episode_ends, the encoder's sha256): a policy needs
the encoder and those latents, not the images. The generated set has states
only: `generated_latents` draws them with gym-pusht's own renderer
(`render_states`), encodes them once and caches the latents in the data
folder (`default_data_dir()/pusht_latents`), keyed by the encoder and the set.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from gpi.data.paths import default_data_dir
from gpi.data.pusht import GENERATED_SHA256, pusht_zarr_path
from gpi.encoders.pca import FeaturePCAEncoder, file_sha256, frame_windows
from gpi.encoders.pose_cnn import PoseEncoder
from gpi.encoders.training import load_pusht_images
from gpi.encoders.vae import VAEEncoder
from gpi.io import atomic_write_bytes
from gpi.metrics import Cosine, Euclidean, StateMetric, Term
from gpi.policy import GPIPolicy
from gpi.tasks.pusht.adapter import WORKSPACE, PushTAdapter
from gpi.tasks.pusht.config import PushTConfig, gpi_policy
from gpi.tasks.pusht.encoders import shipped_checkpoint
from gpi.tasks.pusht.env import make_env, render_states
from gpi.training import read_checkpoint

__all__ = [
    "LATENT_ENCODERS",
    "DEFAULT_CHECKPOINTS",
    "LatentObservationEncoder",
    "build_latent_policy",
    "fit_pca_encoder",
    "generated_latents",
    "latent_database",
    "load_latent_encoder",
    "pusht_latent_metric",
]

LATENT_ENCODERS = ("vae", "pca")
# what this project trained and ships (gpi/encoders/checkpoints/)
DEFAULT_CHECKPOINTS = {"vae": "checkpoints/pusht_vae", "pca": "checkpoints/pusht_pca"}


def _encoder_sha256(kind: str, folder: Path) -> str:
    """Fingerprint of the weights that make the latents."""

    if kind == "vae":
        return file_sha256(folder / "model.safetensors")
    import json

    backbone = json.loads((folder / "config.json").read_text()).get("backbone_sha256", "")
    return hashlib.sha256((file_sha256(folder / "pca.npz") + backbone).encode()).hexdigest()


# the frozen backbone of the shipped PCA encoder: the shipped light CNN pose head
# (its 4 conv layers keep where things are in a 4,608-number descriptor)
PCA_BACKBONE = "checkpoints/pusht_pose_light"


def _backbone_folder(ref: str | None) -> tuple[str, str]:
    """(folder, reference to record) of a pose checkpoint: a path, "shipped:NAME"
    (inside gpi), or None for PCA_BACKBONE."""
    if ref in (None, "", "shipped"):
        ref = "shipped:" + PCA_BACKBONE
    if ref.startswith("shipped:"):
        return shipped_checkpoint(ref[len("shipped:") :]), ref
    return str(ref), str(ref)


def load_latent_encoder(kind: str, checkpoint: str | None = None):
    """(encoder, checkpoint folder): a trained VAE or a fitted PCA over a frozen
    pose backbone (default: the ones shipped with gpi). Needs torch."""
    if kind not in LATENT_ENCODERS:
        raise ValueError(f"encoder: expected one of {LATENT_ENCODERS}, got {kind!r}")
    try:
        import torch  # noqa: F401
    except ImportError:
        raise ValueError(
            f"encoder {kind!r}: needs torch; pip install 'gpi-imitation[vision]'"
        ) from None
    folder = Path(checkpoint or shipped_checkpoint(DEFAULT_CHECKPOINTS[kind]))
    if kind == "vae":
        return VAEEncoder.load(folder), folder

    backbone_dir = _backbone_folder(read_checkpoint(folder, "pca").get("backbone"))[0]
    backbone = PoseEncoder.load(backbone_dir)
    sha = file_sha256(Path(backbone_dir) / "model.safetensors")
    return FeaturePCAEncoder.load(folder, backbone, sha), folder


def fit_pca_encoder(
    data, out, backbone: str | None = None, window: int = 2, n_components: int = 16
):
    """Fit the PCA encoder on the demos at `data` (PushT zarr with images) over the
    backbone of pose checkpoint `backbone` (default: the shipped one); write `out`
    (pca.npz, config.json) and the demos' latent database. Returns the encoder."""
    import json
    import time

    t0 = time.perf_counter()
    folder, ref = _backbone_folder(backbone)
    images, _, _, ends = load_pusht_images(data)
    enc = FeaturePCAEncoder(PoseEncoder.load(folder), window, n_components, ref).fit(images, ends)
    fit_s = time.perf_counter() - t0
    backbone_s = json.loads((Path(folder) / "config.json").read_text()).get("train_seconds", 0.0)
    record = {
        "fit_seconds": fit_s,
        "backbone_train_seconds": backbone_s,
        # what it costs to make from nothing: the backbone's training, then the fit
        "train_seconds": fit_s + backbone_s,
    }
    out = Path(out)
    enc.save(out, file_sha256(Path(folder) / "model.safetensors"), record)
    _write_database(out, enc.demo_latents(), ends, _encoder_sha256("pca", out))
    return enc


def _write_database(
    folder: Path, latents: np.ndarray, ends: np.ndarray, sha: str, name: str = "latents.npz"
) -> None:
    # a temp file of its own, then a rename: two workers may build the same cache
    atomic_write_bytes(
        Path(folder) / name,
        lambda f: np.savez(
            f,
            latents=np.asarray(latents, np.float32),
            episode_ends=np.asarray(ends, np.int64),
            encoder_sha256=np.array(sha),
        ),
    )


def latent_database(encoder, folder: str | Path, data=None, rebuild: bool = False) -> np.ndarray:
    """The demos' latents (N, d) float32: `folder`/latents.npz when it was made by
    this encoder, else computed from the images at `data` (the PushT zarr; default
    the downloaded copy) and written there."""
    folder = Path(folder)
    path = folder / "latents.npz"
    sha = _encoder_sha256(encoder.kind, folder)
    if path.exists() and not rebuild:
        with np.load(path, allow_pickle=False) as z:
            if str(z["encoder_sha256"]) == sha:
                latents = z["latents"]
                if latents.shape[1] != encoder.dim:
                    raise ValueError(
                        f"{path}: latents of dim {latents.shape[1]}, encoder {encoder.dim}"
                    )
                return latents

    images, _, _, ends = load_pusht_images(data or pusht_zarr_path())
    latents = _episode_latents(encoder, ends, lambda a, b: images[a:b])
    _write_database(folder, latents, ends, sha)
    return latents


def _episode_latents(encoder, ends: np.ndarray, frames, chunk: int = 4096) -> np.ndarray:
    """Latents (N, d) of the episodes ending at `ends`, with `frames(a, b)` the images
    of rows a..b: whole episodes at a time (a window never crosses one), about
    `chunk` frames each, so no more than one chunk's descriptors are held."""
    ends = np.asarray(ends, dtype=np.int64)
    out, start, e = [], 0, 0
    while start < (ends[-1] if ends.size else 0):
        stop_e = max(e + 1, int(np.searchsorted(ends, start + chunk, side="right")))
        stop = int(ends[stop_e - 1])
        images = frames(start, stop)
        feats = np.concatenate(
            [encoder.frame_features(images[s : s + 512]) for s in range(0, images.shape[0], 512)]
        )
        windows = frame_windows(stop - start, ends[e:stop_e] - start, encoder.window)
        out.append(encoder.latent(feats[windows]))
        start, e = stop, stop_e
    return np.concatenate(out).astype(np.float32)


def generated_latents(encoder, folder: str | Path, states: list[np.ndarray]) -> np.ndarray:
    """The generated demos' latents (N, d) float32: their `states` (from
    `load_pusht_generated`) drawn by gym-pusht (`render_states`) and encoded,
    cached in `default_data_dir()/pusht_latents` under the encoder's and the
    set's fingerprints (the first time: about 1.5 ms a frame to draw and 0.7–1.4
    to encode, 2–3 minutes for the 65,186 states on two cores)."""
    sha = _encoder_sha256(encoder.kind, Path(folder))
    ends = np.cumsum([s.shape[0] for s in states])
    path = default_data_dir() / "pusht_latents" / (
        f"{encoder.kind}_{sha[:16]}_generated_{GENERATED_SHA256[:16]}.npz"
    )
    if path.exists():
        with np.load(path, allow_pickle=False) as z:
            if str(z["encoder_sha256"]) == sha and np.array_equal(z["episode_ends"], ends):
                return z["latents"]
    all_states = np.concatenate(states)
    env = make_env("pixels")
    try:
        latents = _episode_latents(
            encoder, ends, lambda a, b: render_states(all_states[a:b], env)
        )
    finally:
        env.close()
    path.parent.mkdir(parents=True, exist_ok=True)
    _write_database(path.parent, latents, ends, sha, name=path.name)
    return latents


def pusht_latent_metric(dim: int, w_agent: float = 1.0, w_latent: float = 1.0) -> StateMetric:
    """[agent(2), latent(dim)]: agent Euclidean / 512 (robot) + cosine on the latent (env)."""
    return StateMetric(
        [
            Term("agent", (0, 1), Euclidean(), w_agent / WORKSPACE, "robot"),
            Term("latent", tuple(range(2, 2 + dim)), Cosine(), w_latent, "env"),
        ],
        dim=2 + dim,
    )


def build_latent_policy(
    config: PushTConfig,
    latents: np.ndarray,
    states: list[np.ndarray],
    targets: list[np.ndarray],
) -> GPIPolicy:
    """GPI on [agent position, latent] per demo state; velocities in the world frame."""
    if config.frame != "world":
        raise ValueError(
            "frame: a latent encoder gives no block frame; expected 'world' (the paper's "
            f"absolute), got {config.frame!r}"
        )
    lengths = [s.shape[0] for s in states]
    if sum(lengths) != latents.shape[0]:
        raise ValueError(
            f"latents: {latents.shape[0]} rows for {sum(lengths)} demo states (another dataset?)"
        )
    adapter = PushTAdapter("world")
    parts = np.split(np.asarray(latents, np.float64), np.cumsum(lengths)[:-1])
    feats = [np.concatenate([s[:, 0:2], z], axis=1) for s, z in zip(states, parts)]
    vels = [adapter.velocity_from_env(s, a) for s, a in zip(states, targets)]
    metric = pusht_latent_metric(latents.shape[1], config.w_agent, config.w_latent)
    # β and the latent weight were tuned with distances in raw units: before issue 14,
    # "step" silently gave 1.0 under a cosine term, so the preset names 1.0 itself
    return gpi_policy(config, metric).set_params(distance_unit=1.0).fit(feats, vels)


class LatentObservationEncoder:
    """Pixel observations {pixels (B, 96, 96, 3), agent_pos (B, 2)} → policy states
    (B, 2 + d) [agent_x, agent_y, z]. Keeps each env's descriptors of its last
    `window` frames, so every frame goes through the network once; `reset(env_ids)`
    at an episode's start (the window then repeats its first frame)."""

    def __init__(self, encoder, n_envs: int = 1):
        self.estimator = encoder
        self.window = encoder.window
        self._feats = None
        self._fresh = np.ones(n_envs, dtype=bool)

    def reset(self, env_ids=None) -> None:
        if env_ids is None:
            self._fresh[:] = True
        else:
            self._fresh[np.asarray(env_ids)] = True

    def __call__(self, obs: dict) -> np.ndarray:
        pixels = np.asarray(obs["pixels"])
        agent = np.asarray(obs["agent_pos"], dtype=np.float64)
        single = pixels.ndim == 3
        pixels = pixels[None] if single else pixels
        agent = agent.reshape(-1, 2)
        f = self.estimator.frame_features(pixels)
        if self._feats is None or self._feats.shape[0] != f.shape[0]:
            self._feats = np.repeat(f[:, None], self.window, axis=1)
            self._fresh = np.zeros(f.shape[0], dtype=bool)
        else:
            self._feats[:, :-1] = self._feats[:, 1:].copy()
            self._feats[:, -1] = f
            fresh = np.flatnonzero(self._fresh)
            self._feats[fresh] = f[fresh, None]
            self._fresh[:] = False
        out = np.concatenate([agent, self.estimator.latent(self._feats)], axis=1)
        return out[0] if single else out
