"""PushT task adapter: features, frames and action units between gym-pusht and the core.

The env (`gym_pusht/PushT-v0`, obs_type "state") observes
[agent_x, agent_y, block_x, block_y, block_angle] in pixels of a 512²
workspace and takes a *target position* for the agent's PD controller. GPI
works in velocity (displacement) space, so this module converts both ways,
in one place:

* demos: u = target − agent position (the commanded offset, ~19 px median;
  the per-step motion is ~8 px because the PD controller lags);
* env:   target = agent position + u.

Frames (appendix C.1):
* "absolute": features are the state itself;
* "relative" (object-centric): the agent position in the block frame,
  p̃ = R(−θ)(p_a − p_b); displacements rotate, ũ = R(−θ)u. Positions map
  back as R(θ)p̃ + p_b, displacements (progression, attraction) only rotate:
  u = R(θ)ũ.
The block pose stays in world coordinates (it ranks demos against the goal).

The distance is the paper's weighted sum: w_agent·‖Δp_a‖/512 +
w_block·‖Δp_b‖/512 + w_angle·|wrap(Δθ)|/π, with the full SO(2) angle (the T
has no symmetry). The agent term is the robot part d_rob (it shapes the
attraction), block and angle are the environment part d_env.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np

from gpi.metrics import Angle, Euclidean, StateMetric, Term
from gpi.policy import GPIPolicy
from gpi.runtime import GPIRuntime, RuntimeOptions

__all__ = [
    "WORKSPACE",
    "FRAMES",
    "PushTConfig",
    "PushTAdapter",
    "PushTController",
    "pusht_metric",
    "dp_initial_state",
    "make_env",
    "build_pusht_policy",
]

WORKSPACE = 512.0
FRAMES = ("relative", "absolute")
ENV_ID = "gym_pusht/PushT-v0"


def rotate(theta: np.ndarray, v: np.ndarray) -> np.ndarray:
    """R(θ)·v for v (..., 2), written out elementwise (the same bits for any batch shape)."""
    theta = np.asarray(theta, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    c, s = np.cos(theta), np.sin(theta)
    x, y = v[..., 0], v[..., 1]
    out = np.empty(np.broadcast_shapes(np.shape(x), np.shape(c)) + (2,))
    out[..., 0] = c * x - s * y
    out[..., 1] = s * x + c * y
    return out


def pusht_metric(w_agent: float = 1.0, w_block: float = 1.0, w_angle: float = 1.0) -> StateMetric:
    """The paper's PushT distance on features [agent(2), block(2), angle]."""
    return StateMetric(
        [
            Term("agent", (0, 1), Euclidean(), w_agent / WORKSPACE, "robot"),
            Term("block", (2, 3), Euclidean(), w_block / WORKSPACE, "env"),
            Term("angle", (4,), Angle(), w_angle / np.pi, "env"),
        ],
        dim=5,
    )


class PushTAdapter:
    """Converts env states and actions to GPI features and velocities, and back."""

    def __init__(self, frame: str = "relative"):
        if frame not in FRAMES:
            raise ValueError(f"frame: expected one of {FRAMES}, got {frame!r}")
        self.frame = frame

    def features(self, state: np.ndarray) -> np.ndarray:
        """Env states (..., 5) → GPI features (..., 5)."""
        state = np.asarray(state, dtype=np.float64)
        if self.frame == "absolute":
            return state.copy()
        out = state.copy()
        out[..., 0:2] = rotate(-state[..., 4], state[..., 0:2] - state[..., 2:4])
        return out

    def velocity_from_env(self, state: np.ndarray, target: np.ndarray) -> np.ndarray:
        """Env target positions → GPI velocities in the feature frame."""
        state = np.asarray(state, dtype=np.float64)
        u = np.asarray(target, dtype=np.float64) - state[..., 0:2]
        return u if self.frame == "absolute" else rotate(-state[..., 4], u)

    def velocity_to_world(self, state: np.ndarray, u: np.ndarray) -> np.ndarray:
        """A GPI velocity (feature frame) → a world displacement (only rotates)."""
        u = np.asarray(u, dtype=np.float64)
        return u if self.frame == "absolute" else rotate(np.asarray(state)[..., 4], u)

    def position_to_world(self, state: np.ndarray, p: np.ndarray) -> np.ndarray:
        """An agent position in features → world pixels: R(θ)p̃ + p_b (relative)."""
        p = np.asarray(p, dtype=np.float64)
        if self.frame == "absolute":
            return p
        state = np.asarray(state)
        return rotate(state[..., 4], p) + state[..., 2:4]

    def env_action(self, state: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Target position for the env: agent position + world displacement, in [0, 512]."""
        state = np.asarray(state, dtype=np.float64)
        target = state[..., 0:2] + self.velocity_to_world(state, u)
        return np.clip(target, 0.0, WORKSPACE)

    # the runtime's action frame (smoothing): world displacements. Features keep the
    # block angle at index 4, so they rotate as the env state does.
    def to_common(self, features: np.ndarray, u: np.ndarray) -> np.ndarray:
        return self.velocity_to_world(features, u)

    def from_common(self, features: np.ndarray, u: np.ndarray) -> np.ndarray:
        u = np.asarray(u, dtype=np.float64)
        return u if self.frame == "absolute" else rotate(-np.asarray(features)[..., 4], u)

    def demos(self, states: list[np.ndarray], targets: list[np.ndarray]):
        """Demo episodes (states, env actions) → (features, velocities) per episode."""
        feats = [self.features(s) for s in states]
        vels = [self.velocity_from_env(s, a) for s, a in zip(states, targets)]
        return feats, vels


@dataclass(frozen=True)
class PushTConfig:
    """One PushT GPI policy: adapter frame, metric weights, policy and runtime options."""

    frame: str = "relative"
    w_agent: float = 1.0
    w_block: float = 1.0
    w_angle: float = 1.0
    # pixels through a latent encoder (gpi.tasks.pusht_latent): the cosine term's weight
    w_latent: float = 1.0
    k: int = 3
    beta: float = 1.0
    lambda1: float = 1.0
    lambda2: float = 0.5
    projection: str = "curve"
    # True: progression is zero at a demo's last state. The PushT demos end on
    # success, mid-push; False keeps their last commanded offset.
    stop_at_end: bool = True
    backend: str = "auto"  # nearest-demo search (gpi.search); same actions, other speed
    # noise σ is given in normalised units (the paper's 0.1 → 0.001): 1 unit = 512 px
    runtime: RuntimeOptions = field(default_factory=lambda: RuntimeOptions(noise_scale=WORKSPACE))

    def __post_init__(self):
        if self.frame not in FRAMES:
            raise ValueError(f"frame: expected one of {FRAMES}, got {self.frame!r}")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["runtime"] = self.runtime.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: dict) -> PushTConfig:
        d = dict(d)
        names = {f.name for f in fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"pusht config: unknown keys {sorted(unknown)}")
        rt = d.pop("runtime", {}) or {}
        return cls(**d, runtime=RuntimeOptions(**rt))

    def replace(self, **changes) -> PushTConfig:
        """A copy with some fields changed; runtime fields may be given flat."""
        rt_names = {f.name for f in fields(RuntimeOptions)}
        rt = {k: changes.pop(k) for k in list(changes) if k in rt_names}
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d.update(changes)
        if rt:
            d["runtime"] = RuntimeOptions(**{**asdict(self.runtime), **rt})
        return PushTConfig(**d)


def build_pusht_policy(
    config: PushTConfig, states: list[np.ndarray], targets: list[np.ndarray]
) -> GPIPolicy:
    """Fit the GPI policy for `config` on PushT demos (env states and target actions)."""
    adapter = PushTAdapter(config.frame)
    feats, vels = adapter.demos(states, targets)
    metric = pusht_metric(config.w_agent, config.w_block, config.w_angle)
    return gpi_policy(config, metric).fit(feats, vels)


def gpi_policy(config: PushTConfig, metric: StateMetric) -> GPIPolicy:
    """The (unfitted) GPI policy of `config` over `metric`, the agent actuated."""
    return GPIPolicy(
        k=config.k,
        beta=config.beta,
        lambda1=config.lambda1,
        lambda2=config.lambda2,
        metric=metric,
        actuated=[0, 1],
        projection=config.projection,
        stop_at_end=config.stop_at_end,
        backend=config.backend,
    )


class PushTController:
    """Env observations in, env target positions out, for `n_envs` envs.

    Runs the GPI runtime on features, then maps the velocity back to the
    world. `last_query` / `last_input` explain the last search (for videos).
    """

    def __init__(self, policy: GPIPolicy, config: PushTConfig, n_envs: int = 1):
        self.policy = policy
        self.config = config
        self.adapter = PushTAdapter(config.frame)
        self.runtime = GPIRuntime(policy, config.runtime, n_envs=n_envs, action_frame=self.adapter)

    def reset(self, seed=None, env_ids=None) -> None:
        """New episodes for all envs or for `env_ids` (see `GPIRuntime.reset`)."""
        self.runtime.reset(seed=seed, env_ids=env_ids)

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Env target positions for env states (n_envs, 5) (or one state (5,))."""
        obs = np.asarray(obs, dtype=np.float64)
        u = self.runtime.step(self.adapter.features(obs))
        return self.adapter.env_action(obs, u)

    @property
    def queried(self) -> np.ndarray:
        """Which envs ran a search at the last step (others replayed a chunk)."""
        return self.runtime.queried

    def chosen_agent_point(self, obs: np.ndarray, env: int = 0) -> np.ndarray | None:
        """World position of env `env`'s nearest demo agent point (its top demo) in
        its last search, for drawing."""
        q = self.runtime.last_query
        if q is None:
            return None
        rows = np.flatnonzero(self.runtime.last_envs == env)
        if rows.size == 0:
            return None
        p = q.point[rows[0], 0, 0:2]
        return self.adapter.position_to_world(
            np.asarray(obs, dtype=np.float64).reshape(-1, 5)[env], p
        )


def dp_initial_state(seed: int) -> np.ndarray:
    """Diffusion Policy's reset rule for env seed `seed` (protocols.md)."""
    rs = np.random.RandomState(seed=seed)
    return np.array(
        [
            rs.randint(50, 450),
            rs.randint(50, 450),
            rs.randint(100, 400),
            rs.randint(100, 400),
            rs.randn() * 2 * np.pi - np.pi,
        ],
        dtype=np.float64,
    )


OBS_TYPES = {"state": "state", "pixels": "pixels_agent_pos"}
# image → block pose (then the state policy), and image → latent (gpi.tasks.pusht_latent)
POSE_ENCODERS = ("segment", "pose")
ENCODERS = POSE_ENCODERS + ("vae", "pca")
# the pose head this project trained (`gpi train encoder pusht --kind pose --arch
# keypoints`), shipped; the first light CNN stays shipped as the PCA encoder's backbone
DEFAULT_POSE_CHECKPOINT = "checkpoints/pusht_pose_keypoints"


def make_env(obs: str = "state"):
    """The real gym-pusht env (max 300 steps): state observations, or "pixels"
    (obs_type pixels_agent_pos: a 96×96 RGB image and the agent position)."""
    import gym_pusht  # noqa: F401  (registers gym_pusht/PushT-v0)
    import gymnasium as gym

    if obs not in OBS_TYPES:
        raise ValueError(f"obs: expected one of {sorted(OBS_TYPES)}, got {obs!r}")
    return gym.make(ENV_ID, obs_type=OBS_TYPES[obs], render_mode="rgb_array")


def pusht_renders(n_images: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Env pixel observations (n, 96, 96, 3) of random states and the block poses
    (n, 3) the env reports for them (it moves the block on reset, so the request
    is not the label)."""
    env = make_env("pixels")
    rng = np.random.default_rng(seed)
    images, poses = [], []
    for _ in range(n_images):
        state = np.r_[rng.uniform(50, 450, 2), rng.uniform(100, 400, 2), rng.uniform(-np.pi, np.pi)]
        obs, info = env.reset(seed=0, options={"reset_to_state": state})
        images.append(obs["pixels"])
        poses.append(info["block_pose"])
    env.close()
    return np.array(images), np.array(poses, dtype=np.float64)


def render_states(states: np.ndarray, env=None) -> np.ndarray:
    """gym-pusht's 96×96 pixel observations of env states (n, 5), drawn exactly at
    those states: the bodies are placed and drawn without a physics step
    (`reset_to_state` steps the physics, and the block moves when the agent
    overlaps it). The demos' `img` frames are these renders (`frame_check`)."""
    states = np.asarray(states, dtype=np.float64).reshape(-1, 5)
    own = env is None
    env = make_env("pixels") if own else env
    env.reset(seed=0)
    u = env.unwrapped
    images = np.empty((states.shape[0], 96, 96, 3), dtype=np.uint8)
    for n, s in enumerate(states):
        u.agent.position = (float(s[0]), float(s[1]))
        u.block.angle = float(s[4])
        u.block.position = (float(s[2]), float(s[3]))
        for shape in u.space.shapes:  # pymunk draws from cached world vertices
            shape.cache_bb()
        images[n] = u.get_obs()["pixels"]
    if own:
        env.close()
    return images


def frame_check(data=None, n_frames: int = 300, seed: int = 0) -> dict:
    """How far the env's renders are from the demos' stored `img` frames, at the
    demos' own states (`data`: the PushT zarr, default the downloaded copy):
    mean |difference| per pixel channel (0..255), the fraction of channels off
    by more than 8 (anti-aliased edges), and the worst frame's mean."""
    from gpi.data.pusht import pusht_zarr_path
    from gpi.data.replay import read_replay_buffer

    buf = read_replay_buffer(data or pusht_zarr_path(), keys=("img", "state"))
    states = buf.data["state"]
    idx = np.sort(np.random.default_rng(seed).choice(states.shape[0], n_frames, replace=False))
    diff = np.abs(render_states(states[idx]).astype(np.float64) - buf.data["img"][idx])
    return {
        "frames": int(n_frames),
        "mean_abs_diff": float(diff.mean()),
        "frac_channels_off_by_more_than_8": float((diff > 8).mean()),
        "worst_frame_mean_abs_diff": float(diff.mean(axis=(1, 2, 3)).max()),
    }


def shipped_checkpoint(name: str) -> str:
    """The folder of an encoder checkpoint shipped inside gpi (`gpi/encoders/NAME`)."""
    from importlib import resources

    return str(resources.files("gpi.encoders").joinpath(name))


def calibrate_segment_encoder(n_images: int = 300, seed: int = 0):
    """A `SegmentPoseEstimator` calibrated on `n_images` env renders of random
    states (`pusht_renders`; about 1 s)."""
    from gpi.encoders.segment import SegmentPoseEstimator

    return SegmentPoseEstimator(WORKSPACE).fit(*pusht_renders(n_images, seed))


def load_encoder(kind: str, checkpoint: str | None = None):
    """An image → block pose estimator: "segment" (calibrated now) or "pose" (the
    learned head in `checkpoint`, default the one shipped with gpi; needs torch)."""
    if kind not in POSE_ENCODERS:
        raise ValueError(f"encoder: expected one of {POSE_ENCODERS}, got {kind!r}")
    if kind == "segment":
        if checkpoint:
            raise ValueError("checkpoint: the segment encoder has none (it calibrates itself)")
        return calibrate_segment_encoder()
    try:
        from gpi.encoders.pose_cnn import PoseEncoder
    except ImportError:
        raise ValueError(
            "encoder 'pose': needs torch; pip install 'gpi-imitation[vision]'"
        ) from None
    if checkpoint is None:
        checkpoint = shipped_checkpoint(DEFAULT_POSE_CHECKPOINT)
    return PoseEncoder.load(checkpoint)


class PixelStateEncoder:
    """Pixel observations {pixels (B, H, W, 3), agent_pos (B, 2)} → estimated env
    states (B, 5) [agent_x, agent_y, block_x, block_y, θ] for the state policy."""

    def __init__(self, estimator):
        self.estimator = estimator

    def reset(self, env_ids=None) -> None:
        """Nothing to forget: each frame is estimated on its own."""

    def __call__(self, obs: dict) -> np.ndarray:
        pixels = np.asarray(obs["pixels"])
        agent = np.asarray(obs["agent_pos"], dtype=np.float64)
        if pixels.ndim == 3:
            return np.r_[agent, self.estimator.predict(pixels)]
        return np.concatenate([agent, self.estimator.predict(pixels)], axis=1)


def load_policy_file(path) -> tuple[GPIPolicy, PushTConfig]:
    """A policy saved by `gpi fit pusht` (GPI policy + its PushT config)."""
    policy = GPIPolicy.load(path)
    meta = policy.metadata_
    if meta.get("task") != "pusht" or "config" not in meta:
        raise ValueError(f"{path}: not a PushT policy file (no pusht config inside)")
    return policy, PushTConfig.from_dict(meta["config"])


def save_policy_file(path, policy: GPIPolicy, config: PushTConfig) -> None:
    policy.save(path, metadata={"task": "pusht", "config": config.to_dict()})


class PushTEpisodeRunner:
    """One worker's vector env + batched controller for the evaluation harness.

    spec: {"config": PushTConfig dict} or {"policy_file": path}, and
    optionally {"data": zarr path} (default: the demos embedded in gpi),
    {"envs": B} (episodes stepped together, default 1).

    `run_batch` plays a list of episodes on a gymnasium `SyncVectorEnv` of B
    PushT envs: each step is one `act_batch`-style call for all running
    envs; an env that finishes takes the next episode. Every episode's env
    and random stream depend only on its own seeds, so results do not depend
    on B (tested).
    """

    def __init__(self, spec: dict):
        from gpi.data.pusht import load_pusht_lowdim

        self.spec = spec
        self.n_envs = int(spec.get("envs", 1))
        if self.n_envs < 1:
            raise ValueError(f"envs: expected >= 1 environments, got {self.n_envs}")
        self.obs = spec.get("obs", "state")
        if self.obs not in OBS_TYPES:
            raise ValueError(f"obs: expected one of {sorted(OBS_TYPES)}, got {self.obs!r}")
        kind = spec.get("encoder", "segment") if self.obs == "pixels" else None
        if kind is not None and kind not in ENCODERS:
            raise ValueError(f"encoder: expected one of {ENCODERS}, got {kind!r}")
        latent = kind in ENCODERS and kind not in POSE_ENCODERS
        self.kind = spec.get("policy", "gpi")  # gpi, or a baseline (gpi.tasks.pusht_baselines)
        if self.kind not in ("gpi", "knn", "dp"):
            raise ValueError(f"policy: expected one of ('gpi', 'knn', 'dp'), got {self.kind!r}")
        if self.kind != "gpi" and (latent or spec.get("policy_file")):
            raise ValueError(
                f"policy {self.kind!r}: runs on states or pose encoders, no policy file"
            )
        if self.kind == "dp" and self.obs != "state":
            raise ValueError("policy 'dp': the state-based Diffusion Policy needs obs 'state'")
        if spec.get("policy_file"):
            if latent:
                raise ValueError(f"policy_file: a latent encoder ({kind}) builds its own policy")
            self.policy, self.config = load_policy_file(spec["policy_file"])
        else:
            self.config = PushTConfig.from_dict(spec["config"])
            states, targets = load_pusht_lowdim(spec.get("data"))
        self.encoder = None
        if latent:
            from gpi.tasks.pusht_latent import (
                LatentObservationEncoder,
                build_latent_policy,
                latent_database,
                load_latent_encoder,
            )

            estimator, folder = load_latent_encoder(kind, spec.get("checkpoint"))
            latents = latent_database(estimator, folder, spec.get("data"))
            self.policy = build_latent_policy(self.config, latents, states, targets)
            self.encoder = LatentObservationEncoder(estimator, self.n_envs)
        elif self.kind == "knn":
            from gpi.tasks.pusht_baselines import build_knn_policy

            self.policy = build_knn_policy(self.config, states, targets)
            self.n_demos = len(states)
        elif self.kind == "dp":
            from gpi.baselines.diffusion import DiffusionPolicy

            if not spec.get("checkpoint"):
                raise ValueError("policy 'dp': --checkpoint DIR (from `gpi baseline train dp`)")
            self.policy = DiffusionPolicy.load(spec["checkpoint"], spec.get("sampler", "ddim10"))
            self.n_demos = len(states)
        else:
            if not spec.get("policy_file"):
                self.policy = build_pusht_policy(self.config, states, targets)
        if kind is not None and not latent:
            self.encoder = PixelStateEncoder(load_encoder(kind, spec.get("checkpoint")))
        self._vec = None

    def describe(self) -> dict:
        encoder = None
        if self.encoder is not None:
            encoder = self.encoder.estimator.to_dict()
            if encoder["kind"] == "segment":
                encoder["calibration"] = "calibrate_segment_encoder(n_images=300, seed=0)"
            else:
                encoder["checkpoint"] = self.spec.get("checkpoint") or "shipped"
                encoder["train_seconds"] = _train_seconds(
                    encoder["kind"], self.spec.get("checkpoint")
                )
        if self.kind != "gpi":
            return self._describe_baseline(encoder)
        return {
            "policy": {
                "name": "gpi",
                "obs": self.obs,
                "encoder": encoder,
                "config": self.config.to_dict(),
                "params": self.policy.get_config(),
                "policy_file": self.spec.get("policy_file"),
                "data": self.spec.get("data") or "embedded",
                "n_demos": self.policy.demos_.n_episodes,
            },
            "n_demo_states": self.policy.demos_.n_states,
            "policy_bytes": self.policy.nbytes
            + (self.encoder.estimator.nbytes if self.encoder is not None else 0),
        }

    def _describe_baseline(self, encoder) -> dict:
        p = self.policy
        if self.kind == "knn":
            name, params = "knn", {"k": p.k, "beta": p.beta, "distance_unit": p.unit_}
            n_states, parameters = int(p.states_.shape[0]), 0
        else:
            name = f"dp-{p.sampler}-{p.config.size}"
            params = {**p.config.to_dict(), "sampler": p.sampler}
            n_states, parameters = None, p.parameters
        return {
            "policy": {
                "name": name,
                "obs": self.obs,
                "encoder": encoder,
                "config": self.config.to_dict(),
                "params": params,
                "checkpoint": self.spec.get("checkpoint") if self.kind == "dp" else None,
                "data": self.spec.get("data") or "embedded",
                "n_demos": self.n_demos,
                "parameters": parameters,
                "epochs": getattr(p, "trained_epochs", None),
                "train_seconds": getattr(p, "train_seconds", None),
            },
            "n_demo_states": n_states,
            "policy_bytes": p.nbytes
            + (self.encoder.estimator.nbytes if self.encoder is not None else 0),
        }

    def _controller(self):
        from gpi.tasks.pusht_baselines import DPController, KNNController

        if self.kind == "knn":
            return KNNController(self.policy, self.config, n_envs=self.n_envs)
        if self.kind == "dp":
            return DPController(self.policy, n_envs=self.n_envs)
        return PushTController(self.policy, self.config, n_envs=self.n_envs)

    def _vector(self):
        if self._vec is None:
            import gymnasium as gym
            from gymnasium.vector import AutoresetMode

            self._vec = gym.vector.SyncVectorEnv(
                [lambda: make_env(self.obs)] * self.n_envs, autoreset_mode=AutoresetMode.DISABLED
            )
            self._vec.reset(seed=0)  # every env once, so single envs can be reset alone
            self.controller = self._controller()
        return self._vec, self.controller

    def run_batch(self, jobs: list, max_steps: int) -> dict:
        """Play `jobs` [(env seed, policy seed, video path or None), …].

        Returns {"episodes": [{max_reward, success, steps}, …] in job order,
        "call_us": wall time of each batched policy call after the first (with
        pixels: the encoder included), "per_query_us": the same divided by the
        envs it served, "step_us"}.
        """
        import time

        from gpi.eval.harness import episode_stream_seed

        vec, ctl = self._vector()
        B = self.n_envs
        pending = list(range(len(jobs)))[::-1]
        episodes: list = [None] * len(jobs)
        job_of = np.full(B, -1)
        reward = np.zeros(B)
        count = np.zeros(B, dtype=np.int64)
        frames: list = [None] * B
        raw: dict = {}  # the envs' last observations, by key (state: one key)

        def keep(o, i=None) -> None:
            # store the env observation o (all envs, or env i's row)
            items = o.items() if isinstance(o, dict) else [("state", o)]
            for k, v in items:
                if i is None or k not in raw:
                    raw[k] = np.array(v)
                else:
                    raw[k][i] = v[i]

        def start(i: int) -> None:
            # the next episode in env i (or a stand-in reset when none is left, so
            # the idle env can keep stepping unseen)
            k = pending.pop() if pending else -1
            seed, policy_seed, video = jobs[k] if k >= 0 else (jobs[0][0], 0, None)
            mask = np.zeros(B, dtype=bool)
            mask[i] = True
            o, _ = vec.reset(
                seed=[seed if j == i else None for j in range(B)],
                options={"reset_mask": mask, "reset_to_state": dp_initial_state(seed)},
            )
            keep(o, i)
            ctl.reset(seed=[episode_stream_seed(policy_seed, seed)], env_ids=[i])
            if self.encoder is not None:
                self.encoder.reset([i])
            job_of[i], reward[i], count[i] = k, 0.0, 0
            frames[i] = [] if video else None

        for i in range(B):
            start(i)
        call_us, per_query_us, step_us = [], [], []
        first = True
        while np.any(job_of >= 0):
            t0 = time.perf_counter()
            # the encoder is part of the policy step
            obs = raw["state"].astype(np.float64) if self.encoder is None else self.encoder(raw)
            action = ctl.act(obs)
            dt = (time.perf_counter() - t0) * 1e6
            active = job_of >= 0
            if not first:  # the first call is the warm-up
                step_us.append(dt)
                if np.any(ctl.queried & active):
                    call_us.append(dt)
                    per_query_us.append(dt / active.sum())
            first = False
            for i in np.flatnonzero(active & np.array([f is not None for f in frames])):
                frames[i].append(_frame(vec.envs[i], ctl, obs, action, i))
            obs_next, r, terminated, truncated, info = vec.step(action)
            success = info.get("is_success", terminated)
            keep(obs_next)
            for i in np.flatnonzero(active):
                count[i] += 1
                reward[i] = max(reward[i], float(r[i]))
                done = bool(success[i]) or bool(truncated[i]) or count[i] >= max_steps
                if not done:
                    continue
                k = int(job_of[i])
                if frames[i] is not None:
                    from gpi.eval.video import write_mp4

                    frames[i].append(_frame(vec.envs[i], ctl, obs, None, i))
                    write_mp4(jobs[k][2], frames[i])
                episodes[k] = {
                    # gym-pusht's coverage (shapely) can differ in the last bit between
                    # env instances for the same block pose; 12 decimals keep result
                    # files identical
                    "max_reward": round(float(reward[i]), 12),
                    "success": bool(success[i]),
                    "steps": int(count[i]),
                }
                start(i)
            # idle envs that ended stay reset (a disabled-autoreset vector env
            # refuses to step a finished env)
            for i in np.flatnonzero(~active & (np.asarray(terminated) | np.asarray(truncated))):
                start(i)
        return {
            "episodes": episodes,
            "call_us": call_us,
            "per_query_us": per_query_us,
            "step_us": step_us,
        }


def _train_seconds(kind: str, checkpoint: str | None) -> float | None:
    """Training time recorded in an encoder checkpoint's config.json (for PCA: its
    backbone's training plus the fit)."""
    from gpi.tasks.pusht_latent import DEFAULT_CHECKPOINTS

    shipped = {"pose": DEFAULT_POSE_CHECKPOINT, **DEFAULT_CHECKPOINTS}
    folder = checkpoint or shipped_checkpoint(shipped[kind])
    try:
        meta = json.loads((Path(folder) / "config.json").read_text())
    except (OSError, ValueError):
        return None
    return meta.get("train_seconds")


def _frame(env, ctl: PushTController, obs, action, i: int = 0) -> np.ndarray:
    """Env i's frame with the chosen demo agent point (orange ring) and the target
    (red cross)."""
    import cv2

    img = np.ascontiguousarray(env.render())
    scale = img.shape[0] / WORKSPACE
    demo_pt = ctl.chosen_agent_point(obs, i)
    if demo_pt is not None:
        c = tuple(int(v) for v in np.round(demo_pt * scale))
        cv2.circle(img, c, 9, (255, 140, 0), 2)
    if action is not None:
        a = np.asarray(action).reshape(-1, 2)[i]
        c = tuple(int(v) for v in np.round(a * scale))
        cv2.drawMarker(img, c, (220, 40, 40), cv2.MARKER_CROSS, 14, 2)
    return img


# Presets. "default": the core defaults in the block frame. "tuned": the choice
# of `gpi sweep pusht` on the tune seeds, copied verbatim from its record
# (docs/sweeps/pusht_tune.json → pusht_tuned.json beside this file).
def _tuned_preset() -> PushTConfig:
    from importlib import resources

    text = resources.files("gpi.tasks").joinpath("pusht_tuned.json").read_text()
    return PushTConfig.from_dict(json.loads(text)["chosen"])


PUSHT_PRESETS: dict[str, PushTConfig] = {
    "default": PushTConfig(),
    "tuned": _tuned_preset(),
    # latent encoders (appendices C.3, C.4): the closest demo, λ1 = λ2 = 1, the pair
    # just used left out at the next step (the paper's), and the latent's weight
    # against the agent's chosen on tune seeds (docs/sweeps/pusht_latent_tune.json)
    "latent": PushTConfig(
        frame="absolute",
        w_latent=0.1,
        k=1,
        lambda1=1.0,
        lambda2=1.0,
        projection="sample",
        stop_at_end=False,
        runtime=RuntimeOptions(noise_scale=WORKSPACE, suppress_steps=1),
    ),
}
