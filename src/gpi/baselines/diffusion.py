"""Diffusion Policy (Chi et al. 2023), CNN variant, state-based PushT: the baseline.

Written for this project from the paper's description:

* a conditional 1D temporal UNet over the action chunk: residual blocks of
  two Conv1d–GroupNorm–Mish layers, FiLM-conditioned (per-channel scale and
  bias) on the diffusion step's sinusoidal embedding and the flattened
  observation window; down dims (256, 512, 1024) published, (64, 128, 256)
  small;
* observation horizon 2, prediction horizon 16, action horizon 8: plan a
  16-step chunk from the last 2 observations, execute 8 of it (from the
  current step), plan again (receding horizon);
* DDPM training with 100 steps (ε-prediction, squared-cosine β schedule),
  AdamW 1e-4, cosine learning rate with warm-up, EMA of the weights for
  inference; sampling with DDPM-100 or DDIM-10 (`diffusers` schedulers);
* min–max normalisation of observations and actions to [−1, 1], fitted on
  the training demos.

Observations are [agent x, y, block x, y, cos θ, sin θ] (the env state with
the angle unwrapped onto the circle); actions the env's target positions.
Checkpoints: safetensors + JSON (`gpi.training`). Needs torch and diffusers.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from gpi.training import episode_split, load_checkpoint, run_training, start_record

__all__ = [
    "DPConfig",
    "DiffusionPolicy",
    "RecedingHorizonController",
    "train_diffusion_policy",
    "dp_observation",
]

SIZES = {"small": (64, 128, 256), "paper": (256, 512, 1024)}
SAMPLERS = ("ddim10", "ddpm100")


@dataclass(frozen=True)
class DPConfig:
    """One Diffusion Policy: network size, horizons, diffusion and training options."""

    size: str = "small"  # "small" | "paper" (down dims)
    step_embed_dim: int = 128  # the published model: 256
    kernel_size: int = 5
    n_groups: int = 8
    obs_horizon: int = 2
    pred_horizon: int = 16
    action_horizon: int = 8
    train_steps: int = 100  # DDPM steps
    epochs: int = 100
    batch_size: int = 256
    lr: float = 1e-4
    weight_decay: float = 1e-6
    warmup_steps: int = 500
    ema_power: float = 0.75
    ema_max: float = 0.9999
    val_fraction: float = 0.05
    seed: int = 0
    # the observation and action sizes (PushT: [agent, block, cos θ, sin θ] and a target)
    obs_dim: int = 6
    action_dim: int = 2

    def __post_init__(self):
        if self.size not in SIZES:
            raise ValueError(f"size: expected one of {sorted(SIZES)}, got {self.size!r}")
        if self.pred_horizon % 4:
            raise ValueError(
                f"pred_horizon: expected a multiple of 4 (two halvings), got {self.pred_horizon}"
            )
        if not 1 <= self.action_horizon <= self.pred_horizon - self.obs_horizon + 1:
            raise ValueError(
                f"action_horizon: expected 1..{self.pred_horizon - self.obs_horizon + 1}, "
                f"got {self.action_horizon}"
            )

    @property
    def down_dims(self) -> tuple[int, ...]:
        return SIZES[self.size]

    @classmethod
    def paper(cls) -> DPConfig:
        """The published PushT state model: down dims 256/512/1024, step embedding 256."""
        return cls(size="paper", step_embed_dim=256)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> DPConfig:
        return cls(**d)


def dp_observation(state: np.ndarray) -> np.ndarray:
    """Env states (..., 5) → DP observations (..., 6): the angle as (cos, sin)."""
    s = np.asarray(state, dtype=np.float64)
    return np.concatenate([s[..., :4], np.cos(s[..., 4:5]), np.sin(s[..., 4:5])], axis=-1)


def _build(cfg: DPConfig):
    import torch
    from torch import nn

    def block(c_in, c_out):
        return nn.Sequential(
            nn.Conv1d(c_in, c_out, cfg.kernel_size, padding=cfg.kernel_size // 2),
            nn.GroupNorm(cfg.n_groups, c_out),
            nn.Mish(),
        )

    class Residual(nn.Module):
        """Two conv blocks; FiLM (scale, bias per channel) from the condition between them."""

        def __init__(self, c_in, c_out, cond_dim):
            super().__init__()
            self.a, self.b = block(c_in, c_out), block(c_out, c_out)
            self.film = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * c_out))
            self.skip = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()

        def forward(self, x, cond):
            scale, bias = self.film(cond).unsqueeze(-1).chunk(2, dim=1)
            return self.b(scale * self.a(x) + bias) + self.skip(x)

    class StepEmbedding(nn.Module):
        def __init__(self, dim):
            super().__init__()
            self.dim = dim
            self.mlp = nn.Sequential(nn.Linear(dim, 4 * dim), nn.Mish(), nn.Linear(4 * dim, dim))

        def forward(self, t):
            half = self.dim // 2
            freq = torch.exp(-math.log(10000.0) * torch.arange(half, device=t.device) / (half - 1))
            e = t.float()[:, None] * freq[None]
            return self.mlp(torch.cat([e.sin(), e.cos()], dim=-1))

    class ConditionalUnet1D(nn.Module):
        """ε(noisy actions (B, T, A), step (B,), observation window (B, H·O)) → (B, T, A)."""

        def __init__(self):
            super().__init__()
            dims = (cfg.action_dim, *cfg.down_dims)
            cond_dim = cfg.step_embed_dim + cfg.obs_horizon * cfg.obs_dim
            self.step = StepEmbedding(cfg.step_embed_dim)
            self.down = nn.ModuleList()
            for i, (a, b) in enumerate(zip(dims[:-1], dims[1:])):
                last = i == len(dims) - 2
                self.down.append(
                    nn.ModuleList(
                        [
                            Residual(a, b, cond_dim),
                            Residual(b, b, cond_dim),
                            nn.Identity() if last else nn.Conv1d(b, b, 3, 2, 1),
                        ]
                    )
                )
            mid = dims[-1]
            self.mid = nn.ModuleList([Residual(mid, mid, cond_dim), Residual(mid, mid, cond_dim)])
            self.up = nn.ModuleList()
            # back up: each level takes the skip of its length, halves the width and
            # doubles the length (the first level's skip is not used, as in DP)
            for a, b in list(zip(dims[1:-1], dims[2:]))[::-1]:
                self.up.append(
                    nn.ModuleList(
                        [
                            Residual(2 * b, a, cond_dim),
                            Residual(a, a, cond_dim),
                            nn.ConvTranspose1d(a, a, 4, 2, 1),
                        ]
                    )
                )
            self.out = nn.Sequential(block(dims[1], dims[1]), nn.Conv1d(dims[1], cfg.action_dim, 1))

        def forward(self, sample, t, obs):
            x = sample.transpose(1, 2)
            cond = torch.cat([self.step(t), obs], dim=-1)
            skips = []
            for res1, res2, down in self.down:
                x = res2(res1(x, cond), cond)
                skips.append(x)
                x = down(x)
            for res in self.mid:
                x = res(x, cond)
            for res1, res2, up in self.up:
                x = torch.cat([x, skips.pop()], dim=1)
                x = up(res2(res1(x, cond), cond))
            return self.out(x).transpose(1, 2)

    return ConditionalUnet1D()


def _schedulers(cfg: DPConfig):
    from diffusers import DDIMScheduler, DDPMScheduler

    common = dict(
        num_train_timesteps=cfg.train_steps,
        beta_schedule="squaredcos_cap_v2",
        clip_sample=True,
        prediction_type="epsilon",
    )
    return DDPMScheduler(**common), DDIMScheduler(**common)


def training_windows(ends: np.ndarray, cfg: DPConfig) -> np.ndarray:
    """(M, pred_horizon) state indices of every training window: a window starts
    obs_horizon − 1 steps before each step t (the last observation is t), runs
    pred_horizon steps, and repeats the episode's first / last step where it
    sticks out (Diffusion Policy's padding)."""
    ends = np.asarray(ends, dtype=np.int64)
    starts = np.concatenate([[0], ends[:-1]])
    rows = []
    lead = cfg.obs_horizon - 1
    for a, b in zip(starts, ends):
        t = np.arange(a, b)  # every step, as the last observation of a window
        idx = t[:, None] - lead + np.arange(cfg.pred_horizon)[None, :]
        rows.append(np.clip(idx, a, b - 1))
    return np.concatenate(rows)


class MinMax:
    """Per-dimension affine map of [lo, hi] onto [−1, 1] (fitted on the demos)."""

    def __init__(self, lo: np.ndarray, hi: np.ndarray):
        self.lo = np.asarray(lo, dtype=np.float64)
        self.hi = np.asarray(hi, dtype=np.float64)
        self.span = np.maximum(self.hi - self.lo, 1e-9)

    @classmethod
    def fit(cls, x: np.ndarray) -> MinMax:
        return cls(x.min(axis=0), x.max(axis=0))

    def forward(self, x):
        return 2.0 * (np.asarray(x, dtype=np.float64) - self.lo) / self.span - 1.0

    def inverse(self, y):
        return (np.asarray(y, dtype=np.float64) + 1.0) / 2.0 * self.span + self.lo

    def to_dict(self) -> dict:
        return {"lo": self.lo.tolist(), "hi": self.hi.tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> MinMax:
        return cls(d["lo"], d["hi"])


class _Trainee:
    """The network and its EMA copy as one module, so one state dict holds both."""

    def __new__(cls, cfg: DPConfig):
        import copy

        from torch import nn

        class Pair(nn.Module):
            def __init__(self):
                super().__init__()
                self.net = _build(cfg)
                self.ema = copy.deepcopy(self.net).requires_grad_(False)

        return Pair()


class DiffusionPolicy:
    """A trained Diffusion Policy: `plan(obs_windows)` → action chunks (B, 16, 2) in env
    units, with the EMA weights; `sampler` "ddim10" or "ddpm100"."""

    def __init__(
        self,
        config: DPConfig,
        net,
        obs_norm: MinMax,
        act_norm: MinMax,
        sampler: str = "ddim10",
        seed: int = 0,
    ):
        import torch

        if sampler not in SAMPLERS:
            raise ValueError(f"sampler: expected one of {SAMPLERS}, got {sampler!r}")
        self.config = config
        self.net = net.eval()
        self.obs_norm, self.act_norm = obs_norm, act_norm
        self.sampler = sampler
        ddpm, ddim = _schedulers(config)
        self.scheduler = ddpm if sampler == "ddpm100" else ddim
        self.scheduler.set_timesteps(config.train_steps if sampler == "ddpm100" else 10)
        self.generator = torch.Generator().manual_seed(seed)
        self.trained_epochs, self.train_seconds = 0, None

    def reseed(self, seed: int) -> None:
        self.generator.manual_seed(int(seed))

    @property
    def parameters(self) -> int:
        return int(sum(p.numel() for p in self.net.parameters()))

    @property
    def nbytes(self) -> int:
        return int(sum(p.numel() * p.element_size() for p in self.net.parameters()))

    def plan(self, obs_windows: np.ndarray, generator=None) -> np.ndarray:
        """Observation windows (B, obs_horizon, obs_dim) → action chunks (B, pred_horizon,
        action_dim), drawing the noise from `generator` (default: the policy's own)."""
        import torch

        generator = generator or self.generator
        obs = np.asarray(obs_windows, dtype=np.float64)
        want = (self.config.obs_horizon, self.config.obs_dim)
        if obs.ndim != 3 or obs.shape[1:] != want:
            raise ValueError(f"obs_windows: expected (B, {want[0]}, {want[1]}), got {obs.shape}")
        b = obs.shape[0]
        cond = torch.as_tensor(self.obs_norm.forward(obs).reshape(b, -1), dtype=torch.float32)
        x = torch.randn((b, self.config.pred_horizon, self.config.action_dim), generator=generator)
        with torch.no_grad():
            for t in self.scheduler.timesteps:
                eps = self.net(x, torch.full((b,), int(t), dtype=torch.long), cond)
                x = self.scheduler.step(eps, t, x, generator=generator).prev_sample
        return self.act_norm.inverse(x.numpy())

    def to_dict(self) -> dict:
        return {"kind": "dp", "sampler": self.sampler, "config": self.config.to_dict()}

    @classmethod
    def load(cls, folder: str | Path, sampler: str = "ddim10", seed: int = 0) -> DiffusionPolicy:
        """The EMA network of a checkpoint written by `train_diffusion_policy`."""
        cfg, pair, meta = load_checkpoint(folder, "dp", DPConfig, _Trainee)
        dp = cls(
            cfg,
            pair.ema,
            MinMax.from_dict(meta["obs_norm"]),
            MinMax.from_dict(meta["action_norm"]),
            sampler,
            seed,
        )
        dp.trained_epochs, dp.train_seconds = int(meta["epoch"]), meta.get("train_seconds")
        return dp

    @classmethod
    def untrained(cls, config: DPConfig, sampler: str = "ddim10") -> DiffusionPolicy:
        """Random weights, unit normalisers: for latency and memory only."""
        import torch

        torch.manual_seed(config.seed)
        unit = MinMax(-np.ones(config.obs_dim), np.ones(config.obs_dim))
        act = MinMax(-np.ones(config.action_dim), np.ones(config.action_dim))
        return cls(config, _build(config), unit, act, sampler)


def train_diffusion_policy(
    states: list[np.ndarray],
    actions: list[np.ndarray],
    out: str | Path,
    config: DPConfig | None = None,
    resume: bool = False,
    progress: bool = True,
    observe=dp_observation,
) -> dict:
    """Train on demos (states (T, n) and actions (T, m) per episode; `observe` maps
    states to DP observations, PushT's by default, None: as they are); write
    `out`/{model,optimizer}.safetensors, config.json, loss.png. The config's
    obs_dim and action_dim are set from the data."""
    import torch

    out = Path(out)
    observe = observe or (lambda s: np.asarray(s, dtype=np.float64))
    S = np.concatenate([observe(s) for s in states])
    A = np.concatenate([np.asarray(a, dtype=np.float64) for a in actions])
    if config is not None or not resume:
        config = replace(config or DPConfig(), obs_dim=S.shape[1], action_dim=A.shape[1])
    config, meta = start_record(out, "dp", config, DPConfig, resume)
    if (config.obs_dim, config.action_dim) != (S.shape[1], A.shape[1]):
        raise ValueError(
            f"{out}: a checkpoint for {config.obs_dim}-D observations and "
            f"{config.action_dim}-D actions, the demos have {S.shape[1]} and {A.shape[1]}"
        )
    ends = np.cumsum([len(s) for s in states])
    if not resume:  # the normalisers are fitted once, on the demos, and kept
        meta["obs_norm"] = MinMax.fit(S).to_dict()
        meta["action_norm"] = MinMax.fit(A).to_dict()
        meta["n_demos"] = len(states)
    obs_norm, act_norm = MinMax.from_dict(meta["obs_norm"]), MinMax.from_dict(meta["action_norm"])
    torch.manual_seed(config.seed)
    S_n = torch.as_tensor(obs_norm.forward(S), dtype=torch.float32)
    A_n = torch.as_tensor(act_norm.forward(A), dtype=torch.float32)
    windows = training_windows(ends, config)
    last_obs = windows[:, config.obs_horizon - 1]  # the step each window plans from
    train_rows, val_rows = _split_windows(ends, last_obs, config)
    pair = _Trainee(config)
    ddpm, _ = _schedulers(config)
    opt = torch.optim.AdamW(pair.net.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    n_batches = math.ceil(train_rows.size / config.batch_size)
    total_steps = config.epochs * n_batches

    def loss_of(rows, generator=None):
        w = windows[rows]
        obs = S_n[w[:, : config.obs_horizon]].reshape(len(rows), -1)
        act = A_n[w]
        noise = torch.randn(act.shape, generator=generator)
        t = torch.randint(0, config.train_steps, (len(rows),), generator=generator)
        noisy = ddpm.add_noise(act, noise, t)
        return torch.nn.functional.mse_loss(pair.net(noisy, t, obs), noise)

    def after_step():
        step = int(next(iter(opt.state.values()))["step"])
        # cosine learning rate with linear warm-up (over the whole run's steps)
        if step < config.warmup_steps:
            lr = config.lr * step / config.warmup_steps
        else:
            frac = (step - config.warmup_steps) / max(1, total_steps - config.warmup_steps)
            lr = config.lr * 0.5 * (1.0 + math.cos(math.pi * min(1.0, frac)))
        for g in opt.param_groups:
            g["lr"] = lr
        decay = min(config.ema_max, max(0.0, 1.0 - (1.0 + step) ** -config.ema_power))
        with torch.no_grad():
            for e, p in zip(pair.ema.parameters(), pair.net.parameters()):
                e.mul_(decay).add_(p.detach(), alpha=1.0 - decay)
            for e, b in zip(pair.ema.buffers(), pair.net.buffers()):
                e.copy_(b)

    def validate() -> dict:
        g = torch.Generator().manual_seed(config.seed)  # the same draws every epoch
        losses = [
            float(loss_of(val_rows[s : s + 1024], g)) * min(1024, val_rows.size - s)
            for s in range(0, val_rows.size, 1024)
        ]
        return {"val_loss": sum(losses) / val_rows.size}

    return run_training(
        pair,
        opt,
        out,
        meta,
        train_rows,
        lambda rows: loss_of(rows),
        validate,
        config=config,
        resume=resume,
        progress=progress,
        desc="dp",
        ylabel="noise-prediction MSE",
        after_step=after_step,
    )


class RecedingHorizonController:
    """Diffusion Policy's receding horizon per env: keep the last `obs_horizon`
    observations, plan a `pred_horizon` chunk when the queue is empty, execute
    `action_horizon` of it from the current step. Each env draws its noise from
    its own generator (seeded at reset), so episodes do not depend on batching.
    `observe` maps env states to the DP's observations (None: as they are);
    actions are clipped to [low, high]."""

    def __init__(self, dp, n_envs: int = 1, observe=None, low=-np.inf, high=np.inf):
        import torch

        self.policy = dp
        self.cfg = dp.config
        self.n_envs = n_envs
        self.observe = observe
        self.low, self.high = low, high
        self.history = [None] * n_envs
        self.queue: list[list] = [[] for _ in range(n_envs)]
        self.generators = [torch.Generator().manual_seed(0) for _ in range(n_envs)]
        self.queried = np.zeros(n_envs, dtype=bool)

    def reset(self, seed=None, env_ids=None) -> None:
        ids = range(self.n_envs) if env_ids is None else list(env_ids)
        seeds = [None] * len(ids) if seed is None else list(np.atleast_1d(seed))
        for i, s in zip(ids, seeds):
            self.history[i], self.queue[i] = None, []
            self.generators[i].manual_seed(int(s) if s is not None else 0)

    def act(self, obs: np.ndarray) -> np.ndarray:
        single = np.ndim(obs) == 1
        obs = np.atleast_2d(np.asarray(obs, dtype=np.float64))
        o = obs if self.observe is None else self.observe(obs)
        out = np.empty((obs.shape[0], self.cfg.action_dim))
        self.queried[:] = False
        for i in range(obs.shape[0]):
            h = self.history[i]
            h = (
                np.repeat(o[i : i + 1], self.cfg.obs_horizon, 0)
                if h is None
                else np.r_[h[1:], o[i : i + 1]]
            )
            self.history[i] = h
            if not self.queue[i]:
                chunk = self.policy.plan(h[None], generator=self.generators[i])[0]
                start = self.cfg.obs_horizon - 1  # the chunk starts at the oldest observation
                self.queue[i] = list(chunk[start : start + self.cfg.action_horizon])
                self.queried[i] = True
            out[i] = self.queue[i].pop(0)
        out = np.clip(out, self.low, self.high)
        return out[0] if single else out

    @property
    def nbytes(self) -> int:
        return int(self.policy.nbytes)


def _split_windows(ends, last_obs, cfg: DPConfig):
    """Window rows for training and validation, whole episodes held out."""
    train_steps, val_steps = episode_split(ends, cfg.val_fraction, cfg.seed)
    is_val = np.zeros(int(ends[-1]), dtype=bool)
    is_val[val_steps] = True
    rows = np.arange(last_obs.size)
    return rows[~is_val[last_obs]], rows[is_val[last_obs]]
