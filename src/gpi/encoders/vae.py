"""Convolutional VAE on PushT images (appendix C.4): a task-agnostic latent.

Pixels in [0, 1]; the encoder gives a diagonal Gaussian posterior
q(z | I) = N(μ, diag σ²) over z ∈ R^d; the decoder a Gaussian likelihood
p(I | z) = N(Î(z), τ² I) with τ fixed at 0.2; prior N(0, I). The loss per
image is the negative ELBO, Σ (I − Î)² / (2τ²) + KL(q ‖ p) (constants
dropped), trained with Adam 1e-4 for 25 epochs. At run time the decoder is
dropped and μ is the latent; the policy compares latents by cosine.

Checkpoints as the pose head's (`gpi.encoders.training`). Needs torch.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from gpi.encoders.training import CheckpointEncoder, check_images, load_pusht_images
from gpi.training import episode_split, run_training, start_record

__all__ = ["VAEConfig", "VAEEncoder", "train_vae"]


@dataclass(frozen=True)
class VAEConfig:
    """One VAE: architecture and training options (the paper's τ, epochs, lr)."""

    latent_dim: int = 32
    channels: tuple[int, ...] = (16, 32, 64, 128)  # stride-2 conv widths, 96 → 6
    tau: float = 0.2  # likelihood scale: balances reconstruction and KL
    epochs: int = 25
    batch_size: int = 64
    lr: float = 1e-4
    val_fraction: float = 0.1
    seed: int = 0

    def __post_init__(self):
        if self.latent_dim < 1:
            raise ValueError(f"latent_dim: expected >= 1, got {self.latent_dim}")
        if len(self.channels) != 4:
            raise ValueError(f"channels: expected 4 conv widths (96 → 6), got {self.channels}")
        if not self.tau > 0:
            raise ValueError(f"tau: expected > 0, got {self.tau}")
        if not 0 < self.val_fraction < 1:
            raise ValueError(f"val_fraction: expected in (0, 1), got {self.val_fraction!r}")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["channels"] = list(self.channels)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> VAEConfig:
        return cls(**{**d, "channels": tuple(d["channels"])})


def _build(cfg: VAEConfig):
    import torch
    from torch import nn

    class VAE(nn.Module):
        def __init__(self):
            super().__init__()
            layers, c_in = [], 3
            for c in cfg.channels:
                layers += [nn.Conv2d(c_in, c, 4, 2, 1), nn.ReLU()]
                c_in = c
            self.encoder = nn.Sequential(
                *layers, nn.Flatten(), nn.Linear(c_in * 36, 2 * cfg.latent_dim)
            )
            rev = list(cfg.channels[::-1])
            up = []
            for a, b in zip(rev, rev[1:] + [3]):
                up += [nn.ConvTranspose2d(a, b, 4, 2, 1), nn.ReLU()]
            up[-1] = nn.Sigmoid()
            self.decoder = nn.Sequential(
                nn.Linear(cfg.latent_dim, rev[0] * 36), nn.Unflatten(1, (rev[0], 6, 6)), *up
            )

        def posterior(self, x):
            mu, log_var = self.encoder(x).chunk(2, dim=1)
            return mu, log_var.clamp(-20.0, 10.0)

        def neg_elbo(self, x):
            """Per-image negative ELBO (B,), with its reconstruction and KL parts."""
            mu, log_var = self.posterior(x)
            z = mu + torch.randn_like(mu) * torch.exp(0.5 * log_var)
            rec = ((self.decoder(z) - x) ** 2).sum(dim=(1, 2, 3)) / (2 * cfg.tau**2)
            kl = 0.5 * (mu**2 + log_var.exp() - 1.0 - log_var).sum(dim=1)
            return rec + kl, rec, kl

    return VAE()


def _to_unit(images: np.ndarray):
    """uint8 (B, 96, 96, 3) 0..255 → float tensor (B, 3, 96, 96) in [0, 1]."""
    import torch

    x = torch.as_tensor(np.ascontiguousarray(images), dtype=torch.float32)
    return x.permute(0, 3, 1, 2) / 255.0


class VAEEncoder(CheckpointEncoder):
    """The encoder half of a trained VAE: `encode(images)` → posterior means (B, d);
    `embed(windows)` the same on one-frame windows (B, 1, 96, 96, 3)."""

    kind = "vae"
    window = 1
    config_class = VAEConfig
    build = staticmethod(_build)

    def _parameters(self):  # the decoder is not used at run time
        return self.model.encoder.parameters()

    @property
    def dim(self) -> int:
        return self.config.latent_dim

    def encode(self, images: np.ndarray, batch: int = 512) -> np.ndarray:
        import torch

        images = check_images(images)
        single = images.ndim == 3
        images = images[None] if single else images
        with torch.no_grad():
            mu = [
                self.model.posterior(_to_unit(images[s : s + batch]))[0].numpy()
                for s in range(0, images.shape[0], batch)
            ]
        z = np.concatenate(mu).astype(np.float32)
        return z[0] if single else z

    def frame_features(self, images: np.ndarray) -> np.ndarray:
        return self.encode(images[None] if np.ndim(images) == 3 else images)

    def latent(self, window_features: np.ndarray) -> np.ndarray:
        """(B, 1, d) posterior means → (B, d)."""
        return np.asarray(window_features)[:, -1]

    def embed(self, windows: np.ndarray) -> np.ndarray:
        windows = np.asarray(windows)
        if windows.ndim != 5 or windows.shape[1] != 1:
            raise ValueError(f"windows: expected (B, 1, 96, 96, 3), got {windows.shape}")
        return self.encode(windows[:, 0])


def train_vae(
    data: str | Path,
    out: str | Path,
    config: VAEConfig | None = None,
    resume: bool = False,
    progress: bool = True,
) -> dict:
    """Train on the demos' images (validation: held-out episodes); write
    `out`/{model,optimizer}.safetensors, config.json, loss.png; returns the record."""
    import torch

    out = Path(out)
    config, meta = start_record(out, "vae", config, VAEConfig, resume)
    torch.manual_seed(config.seed)
    images, _, _, ends = load_pusht_images(data)
    train_idx, val_idx = episode_split(ends, config.val_fraction, config.seed)
    model = _build(config)
    opt = torch.optim.Adam(model.parameters(), lr=config.lr)

    def batch_loss(idx):
        return model.neg_elbo(_to_unit(images[idx]))[0].mean()

    def validate() -> dict:
        torch.manual_seed(config.seed)  # the same posterior draws every epoch
        parts = [
            model.neg_elbo(_to_unit(images[val_idx[s : s + 256]]))
            for s in range(0, val_idx.size, 256)
        ]
        loss, rec, kl = (torch.cat([p[i] for p in parts]).mean().item() for i in range(3))
        return {"val_loss": loss, "val_reconstruction": rec, "val_kl": kl}

    return run_training(
        model,
        opt,
        out,
        meta,
        train_idx,
        batch_loss,
        validate,
        config=config,
        resume=resume,
        progress=progress,
        desc="vae",
        ylabel="negative ELBO per image",
    )
