"""A toy task that lives only in this folder: a Gymnasium env (a point that reaches a
goal drawn per episode), its scripted expert, and its declaration (spec.toml).

Importing the package registers `toy_reach/Reach-v0`, as a simulator package does;
the declaration names the package, so `gpi eval env:toy_reach/Reach-v0` needs
nothing of gpi's to change."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np

SPEC = Path(__file__).with_name("spec.toml")
SPEED = 0.05  # the largest step per action
RADIUS = 0.04  # success: this close to the goal


class Reach(gym.Env):
    """obs {"agent": (2,), "goal": (2,)}; action: a displacement (2,) clipped to SPEED;
    info["is_success"] within RADIUS of the goal (the episode then terminates)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, render_mode=None):
        self.render_mode = render_mode
        box = gym.spaces.Box(-1.0, 1.0, (2,), np.float64)
        self.observation_space = gym.spaces.Dict({"agent": box, "goal": box})
        self.action_space = gym.spaces.Box(-SPEED, SPEED, (2,), np.float64)

    def _obs(self):
        return {"agent": self.agent.copy(), "goal": self.goal.copy()}

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.agent = self.np_random.uniform(-0.9, 0.9, 2)
        self.goal = self.np_random.uniform(-0.9, 0.9, 2)
        return self._obs(), {"is_success": False}

    def step(self, action):
        step = np.clip(np.asarray(action, np.float64), -SPEED, SPEED)
        self.agent = np.clip(self.agent + step, -1.0, 1.0)
        d = float(np.linalg.norm(self.agent - self.goal))
        success = d < RADIUS
        return self._obs(), -d, success, False, {"is_success": success}

    def render(self):
        img = np.full((64, 64, 3), 255, np.uint8)
        for p, colour in ((self.goal, (0, 160, 0)), (self.agent, (200, 0, 0))):
            i, j = np.clip(((p + 1) / 2 * 63).astype(int), 0, 63)
            img[max(0, j - 2) : j + 3, max(0, i - 2) : i + 3] = colour
        return img


def expert_episode(rng: np.random.Generator, T: int = 60) -> dict:
    """One demo: straight to the goal at full speed, from a random start."""
    agent, goal = rng.uniform(-0.9, 0.9, 2), rng.uniform(-0.9, 0.9, 2)
    while np.linalg.norm(agent - goal) < 0.3:  # a demo of a few steps at least
        goal = rng.uniform(-0.9, 0.9, 2)
    states, actions = [], []
    for _ in range(T):
        gap = goal - agent
        a = gap * min(1.0, SPEED / max(float(np.linalg.norm(gap)), 1e-12))
        states.append(np.r_[agent, goal])
        actions.append(a)
        agent = agent + a
        if np.linalg.norm(agent - goal) < RADIUS / 2:
            break
    return {"observation.state": np.array(states), "action": np.array(actions)}


gym.register("toy_reach/Reach-v0", entry_point=Reach, max_episode_steps=100)
