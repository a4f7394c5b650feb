"""The baselines as PushT controllers, for the same harness as GPI: kNN and Diffusion Policy.

Each is a `gpi.control.Controller`: `act` maps env states (B, 5) to env target
positions (B, 2), `reset(seed, env_ids)` starts episodes; and `queried` says
which envs ran a policy query this step (DP plans one chunk every
`action_horizon` steps).
"""

from __future__ import annotations

import numpy as np

from gpi.baselines.diffusion import RecedingHorizonController, dp_observation
from gpi.baselines.knn import KNNPolicy
from gpi.control import ControllerBase
from gpi.tasks.pusht.adapter import PushTAdapter, pusht_metric
from gpi.tasks.pusht.config import PushTConfig

__all__ = ["POLICIES", "KNNController", "DPController", "build_knn_policy"]

POLICIES = ("gpi", "knn", "dp")


def build_knn_policy(config: PushTConfig, states: list[np.ndarray], targets: list[np.ndarray]):
    """kNN over all demo states with GPI's features and metric, its k and β."""
    adapter = PushTAdapter(config.frame)
    feats, vels = adapter.demos(states, targets)
    metric = pusht_metric(config.w_agent, config.w_block, config.w_angle)
    return KNNPolicy(k=config.gpi.k, beta=config.gpi.beta, metric=metric).fit(feats, vels)


class KNNController(ControllerBase):
    """kNN velocities in GPI's feature frame → env targets (stateless: queries every step)."""

    def __init__(self, knn, config: PushTConfig, n_envs: int = 1):
        super().__init__(n_envs)
        self.policy = knn
        self.adapter = PushTAdapter(config.frame)

    def act(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float64).reshape(-1, 5)
        u = self.policy.act_batch(self.adapter.features(obs))
        return self.adapter.env_action(obs, u)

    @property
    def nbytes(self) -> int:
        return int(self.policy.nbytes)


class DPController(RecedingHorizonController, ControllerBase):
    """The Diffusion Policy on PushT: env states (B, 5) → DP observations, targets
    clipped to the 512-px board (the receding horizon: `RecedingHorizonController`)."""

    def __init__(self, dp, n_envs: int = 1):
        super().__init__(dp, n_envs, observe=dp_observation, low=0.0, high=512.0)

    def act(self, obs: np.ndarray) -> np.ndarray:
        return super().act(np.asarray(obs, dtype=np.float64).reshape(-1, 5))
