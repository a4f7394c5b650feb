"""The real gym-pusht env, Diffusion Policy's initial states, and renders of states."""

from __future__ import annotations

import numpy as np

from gpi.data.pusht import pusht_zarr_path
from gpi.data.replay import read_replay_buffer

__all__ = [
    "ENV_ID",
    "OBS_TYPES",
    "dp_initial_state",
    "dp_reset_options",
    "make_env",
    "pusht_renders",
    "render_states",
    "pusht_coverage",
    "frame_check",
]

ENV_ID = "gym_pusht/PushT-v0"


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


def dp_reset_options(seed: int) -> dict:
    """gym-pusht's reset options for Diffusion Policy's initial state of `seed`."""
    return {"reset_to_state": dp_initial_state(seed)}


OBS_TYPES = {"state": "state", "pixels": "pixels_agent_pos"}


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


def _place(u, s) -> None:
    """Put env `u`'s bodies at state s (agent x, y, block x, y, angle) without a physics
    step (`reset_to_state` steps it, and the block moves when the agent overlaps it)."""
    u.agent.position = (float(s[0]), float(s[1]))
    u.block.angle = float(s[4])
    u.block.position = (float(s[2]), float(s[3]))
    for shape in u.space.shapes:  # pymunk draws and intersects from cached vertices
        shape.cache_bb()


def _at_states(states: np.ndarray, env, obs: str, read, out: np.ndarray) -> np.ndarray:
    """`out[n] = read(env)` with the env's bodies at each of the states (n, 5) (`_place`);
    `env` None: a gym-pusht env of observation type `obs`, made and closed here."""
    own = env is None
    env = make_env(obs) if own else env
    env.reset(seed=0)
    u = env.unwrapped
    for n, s in enumerate(states):
        _place(u, s)
        out[n] = read(u)
    if own:
        env.close()
    return out


def render_states(states: np.ndarray, env=None) -> np.ndarray:
    """gym-pusht's 96×96 pixel observations of env states (n, 5), drawn exactly at
    those states (`_place`). The demos' `img` frames are these renders
    (`frame_check`)."""
    states = np.asarray(states, dtype=np.float64).reshape(-1, 5)
    images = np.empty((states.shape[0], 96, 96, 3), dtype=np.uint8)
    return _at_states(states, env, "pixels", lambda u: u.get_obs()["pixels"], images)


def pusht_coverage(states: np.ndarray, env=None) -> np.ndarray:
    """gym-pusht's own coverage of the goal by the block (`_get_coverage`; its reward is
    this over 0.95, clipped to 1) at env states (n, 5), the bodies placed at each state
    (`_place`)."""
    states = np.asarray(states, dtype=np.float64).reshape(-1, 5)
    coverage = np.empty(states.shape[0])
    return _at_states(states, env, "state", lambda u: u._get_coverage(), coverage)


def frame_check(data=None, n_frames: int = 300, seed: int = 0) -> dict:
    """How far the env's renders are from the demos' stored `img` frames, at the
    demos' own states (`data`: the PushT zarr, default the downloaded copy):
    mean |difference| per pixel channel (0..255), the fraction of channels off
    by more than 8 (anti-aliased edges), and the worst frame's mean."""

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
