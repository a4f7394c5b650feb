"""The baselines as PushT controllers, for the same harness as GPI: kNN and Diffusion Policy.

Each is a `gpi.control.Controller`: `act` maps env states (B, 5) to env target
positions (B, 2), `reset(seed, env_ids)` starts episodes; and `queried` says
which envs ran a policy query this step (DP plans one chunk every
`action_horizon` steps).
"""

from __future__ import annotations

import numpy as np

from gpi.baselines.knn import KNNPolicy
from gpi.tasks.pusht.adapter import PushTAdapter, pusht_metric
from gpi.tasks.pusht.config import PushTConfig

__all__ = ["POLICIES", "KNNController", "DPController", "build_knn_policy"]

POLICIES = ("gpi", "knn", "dp")


def build_knn_policy(config: PushTConfig, states: list[np.ndarray], targets: list[np.ndarray]):
    """kNN over all demo states with GPI's features and metric, its k and β."""
    adapter = PushTAdapter(config.frame)
    feats, vels = adapter.demos(states, targets)
    metric = pusht_metric(config.w_agent, config.w_block, config.w_angle)
    return KNNPolicy(k=config.k, beta=config.beta, metric=metric).fit(feats, vels)


class KNNController:
    """kNN velocities in GPI's feature frame → env targets (stateless: queries every step)."""

    def __init__(self, knn, config: PushTConfig, n_envs: int = 1):
        self.policy = knn
        self.adapter = PushTAdapter(config.frame)
        self.queried = np.ones(n_envs, dtype=bool)

    def reset(self, seed=None, env_ids=None) -> None:
        """Nothing to forget."""

    def act(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float64).reshape(-1, 5)
        u = self.policy.act_batch(self.adapter.features(obs))
        return self.adapter.env_action(obs, u)

    def chosen_agent_point(self, obs, env: int = 0):
        return None


class DPController:
    """Diffusion Policy's receding horizon per env: keep the last `obs_horizon`
    observations, plan a `pred_horizon` chunk when the queue is empty, execute
    `action_horizon` of it from the current step. Each env draws its noise from
    its own generator (seeded at reset), so episodes do not depend on batching."""

    def __init__(self, dp, n_envs: int = 1):
        import torch

        self.policy = dp
        self.cfg = dp.config
        self.n_envs = n_envs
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
        from gpi.baselines.diffusion import dp_observation

        obs = np.asarray(obs, dtype=np.float64).reshape(-1, 5)
        o = dp_observation(obs)
        out = np.empty((obs.shape[0], 2))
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
        return np.clip(out, 0.0, 512.0)

    def chosen_agent_point(self, obs, env: int = 0):
        return None
