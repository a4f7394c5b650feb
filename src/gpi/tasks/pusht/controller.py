"""The GPI controller for PushT envs: GPI's one controller with PushT's adapter."""

from __future__ import annotations

from gpi.control import GPIController
from gpi.policy import GPIPolicy
from gpi.tasks.pusht.adapter import PushTAdapter
from gpi.tasks.pusht.config import PushTConfig, pusht_config_of

__all__ = ["PushTController", "load_controller"]


class PushTController(GPIController):
    """Env states (B, 5) in, env target positions (B, 2) out, for `n_envs` envs: the
    GPI runtime on the adapter's features (block frame or world), the velocity
    mapped back to the world. `explain_last(i)["world_point"]`: env i's top demo
    agent point in world pixels (videos)."""

    def __init__(self, policy: GPIPolicy, config: PushTConfig, n_envs: int = 1):
        self.config = config
        adapter = PushTAdapter(config.frame, policy.demos_.state_dim)
        super().__init__(policy, adapter, config.gpi.runtime, n_envs)


def load_controller(policy: GPIPolicy, path, n_envs: int = 1) -> PushTController:
    """The controller of a loaded `gpi fit pusht` policy file (`gpi.load` reads the file
    once and dispatches here through the task registry)."""
    return PushTController(policy, pusht_config_of(policy, path), n_envs=n_envs)
