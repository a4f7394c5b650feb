"""The GPI controller for PushT envs: features in, env targets out."""

from __future__ import annotations

import numpy as np

from gpi.policy import GPIPolicy
from gpi.runtime import GPIRuntime
from gpi.tasks.pusht.adapter import PushTAdapter
from gpi.tasks.pusht.config import PushTConfig

__all__ = ["PushTController"]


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
