"""PushT as LeRobot's env wrapper presents it, for the LeRobot plugin (`lerobot_policy_gpi`).

LeRobot's PushT batches hold `observation.state` (B, 2), the agent position, and
either `observation.environment_state` (B, 16), the block's 8 keypoints
(obs_type environment_state_agent_pos), or `observation.image` (B, 3, 96, 96) in
[0, 1] (obs_type pixels_agent_pos). GPI's PushT policy reads the 5-D state
[agent x, y, block x, y, θ]:

* keypoints → block pose by a rigid fit (2-D Kabsch): the keypoints are the T's
  polygon vertices moved by the block's rotation and position, so the fit is
  exact up to rounding;
* image → block pose by the segment encoder (`gpi.encoders.segment`).

Everything here is numpy; the plugin turns tensors into arrays and back.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from gpi.data.pusht import load_pusht_generated, load_pusht_lowdim
from gpi.frames import pose2d_from_keypoints
from gpi.policy import GPIPolicy
from gpi.tasks.pusht import PUSHT_PRESETS, add_pusht_demos, build_pusht_policy
from gpi.tasks.pusht.config import load_policy_file, pusht_config_of
from gpi.tasks.pusht.controller import PushTController
from gpi.tasks.pusht.encoders import calibrate_segment_encoder

__all__ = ["PushTFromLeRobot", "block_pose_from_keypoints", "tee_keypoints_local"]


@lru_cache(maxsize=1)
def tee_keypoints_local() -> np.ndarray:
    """(8, 2) the keypoints in the block's own frame, read off gym-pusht itself (the
    block placed at a known pose, its keypoints moved back)."""
    import gym_pusht  # noqa: F401  (registers the env)
    import gymnasium as gym

    env = gym.make("gym_pusht/PushT-v0", obs_type="environment_state_agent_pos")
    try:
        env.reset(seed=0, options={"reset_to_state": [60.0, 60.0, 256.0, 256.0, 0.0]})
        block = env.unwrapped.block
        kp = np.asarray(env.unwrapped.get_keypoints(env.unwrapped._block_shapes), np.float64)
        p, a = np.asarray(block.position, np.float64), float(block.angle)
    finally:
        env.close()
    c, s = np.cos(a), np.sin(a)
    return (kp.reshape(-1, 2) - p) @ np.array([[c, -s], [s, c]])  # R(−a) applied per row


# px: exact keypoints fit to 1e-4 px in float32; more is not the T (zeros, noise, …)
KEYPOINT_RMS_MAX = 1.0


def block_pose_from_keypoints(
    keypoints: np.ndarray, local: np.ndarray | None = None, max_rms: float = KEYPOINT_RMS_MAX
) -> np.ndarray:
    """(B, 3) block x, y, θ from (B, 16) keypoints (or (16,) → (3,)): the rigid fit of
    the T's own keypoints onto them (`gpi.frames.pose2d_from_keypoints`); rows whose fit
    leaves an RMS residual over `max_rms` px are refused: they are not the T's
    keypoints (all zeros, random numbers, another order), and any pose from them
    would be made up."""
    L = tee_keypoints_local() if local is None else np.asarray(local, np.float64)
    return pose2d_from_keypoints(keypoints, L, max_rms)


class PushTFromLeRobot:
    """gpi's PushT policy on LeRobot's PushT batches: `act(batch)` with numpy arrays
    under LeRobot's keys → env target positions (B, 2).

    policy_file: a `gpi fit pusht` file; None: the project's default PushT policy for
    the observation, as `gpi eval pusht` runs it: from keypoints (`pixels` False) the
    generated preset on the embedded human demos and the generated set shipped beside
    them; from the image the human preset on the human demos (`gpi eval pusht --obs
    pixels`'s default). The pixel path calibrates the segment encoder on first use."""

    def __init__(self, policy_file: str | None = None, pixels: bool = False,
                 policy: GPIPolicy | None = None):  # fmt: skip
        """`policy`: the file's policy, already loaded (the plugin reads it once)."""
        if policy is not None:
            self.policy, self.config = policy, pusht_config_of(policy, policy_file)
        elif policy_file:
            self.policy, self.config = load_policy_file(policy_file)
        elif pixels:
            self.config = PUSHT_PRESETS["human"]
            self.policy = build_pusht_policy(self.config, *load_pusht_lowdim(None))
        else:
            self.config = PUSHT_PRESETS["generated"]
            self.policy = build_pusht_policy(self.config, *load_pusht_lowdim(None))
            add_pusht_demos(self.policy, self.config, *load_pusht_generated())
        self._controller = None
        self._encoder = None

    def reset(self) -> None:
        self._controller = None  # rebuilt at the next batch, for its number of envs

    def state(self, batch: dict) -> np.ndarray:
        agent = np.asarray(batch["observation.state"], np.float64).reshape(-1, 2)
        if "observation.environment_state" in batch:
            pose = block_pose_from_keypoints(
                np.asarray(batch["observation.environment_state"]).reshape(len(agent), -1)
            )
        elif "observation.image" in batch:
            if self._encoder is None:
                self._encoder = calibrate_segment_encoder()
            img = np.asarray(batch["observation.image"], np.float64).reshape(len(agent), 3, 96, 96)
            pixels = np.clip(np.rint(img.transpose(0, 2, 3, 1) * 255.0), 0, 255).astype(np.uint8)
            pose = self._encoder.predict(pixels)
        else:
            raise ValueError(
                "PushT batch: needs observation.environment_state or observation.image beside "
                f"observation.state; it has {sorted(batch)}"
            )
        return np.concatenate([agent, pose], axis=1)

    def act(self, batch: dict) -> np.ndarray:

        x = self.state(batch)
        if self._controller is None or self._controller.runtime.n_envs != len(x):
            self._controller = PushTController(self.policy, self.config, n_envs=len(x))
            self._controller.reset()
        return self._controller.act(x)
