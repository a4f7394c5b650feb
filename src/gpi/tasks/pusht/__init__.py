"""PushT: the task adapter (features, frames, action units), its config and presets,
the env, the pixel encoders, the GPI controller, the baselines and the harness runner.

The env (`gym_pusht/PushT-v0`, obs_type "state") observes
[agent_x, agent_y, block_x, block_y, block_angle] in pixels of a 512²
workspace and takes a *target position* for the agent's PD controller. GPI
works in velocity (displacement) space, so this module converts both ways,
in one place:

* demos: u = target − agent position (the commanded offset, ~19 px median;
  the per-step motion is ~8 px because the PD controller lags);
* env:   target = agent position + u.

Frames (appendix C.1):
* "world" (the paper's absolute): features are the state itself;
* "object" (the paper's relative, object-centric; `gpi.frames`): the agent
  position in the block frame,
  p̃ = R(−θ)(p_a − p_b); displacements rotate, ũ = R(−θ)u. Positions map
  back as R(θ)p̃ + p_b, displacements (progression, attraction) only rotate:
  u = R(θ)ũ.
The block pose stays in world coordinates (it ranks demos against the goal).

The distance is the paper's weighted sum: w_agent·‖Δp_a‖/512 +
w_block·‖Δp_b‖/512 + w_angle·|wrap(Δθ)|/π, with the full SO(2) angle (the T
has no symmetry). The agent term is the robot part d_rob (it shapes the
attraction), block and angle are the environment part d_env.


The package's modules, in the order they depend on each other:
`adapter` → `config` → `controller`; `env`; `encoders`; `latent` (pixels →
[agent, latent]); `baselines` (kNN, Diffusion Policy as controllers); `runner`.
"""

from gpi.tasks.pusht.adapter import FRAMES, WORKSPACE, PushTAdapter, pusht_metric, rotate
from gpi.tasks.pusht.config import (
    PUSHT_PRESETS,
    PushTConfig,
    add_pusht_demos,
    build_pusht_policy,
    gpi_policy,
    load_policy_file,
    save_policy_file,
)
from gpi.tasks.pusht.controller import PushTController
from gpi.tasks.pusht.encoders import (
    DEFAULT_POSE_CHECKPOINT,
    ENCODERS,
    POSE_ENCODERS,
    PixelStateEncoder,
    calibrate_segment_encoder,
    load_encoder,
    shipped_checkpoint,
)
from gpi.tasks.pusht.env import (
    ENV_ID,
    OBS_TYPES,
    dp_initial_state,
    frame_check,
    make_env,
    pusht_renders,
    render_states,
)

__all__ = [
    "DEFAULT_POSE_CHECKPOINT",
    "ENCODERS",
    "ENV_ID",
    "FRAMES",
    "OBS_TYPES",
    "POSE_ENCODERS",
    "PUSHT_PRESETS",
    "WORKSPACE",
    "PixelStateEncoder",
    "PushTAdapter",
    "PushTConfig",
    "PushTController",
    "add_pusht_demos",
    "build_pusht_policy",
    "calibrate_segment_encoder",
    "dp_initial_state",
    "frame_check",
    "gpi_policy",
    "load_encoder",
    "load_policy_file",
    "make_env",
    "pusht_metric",
    "pusht_renders",
    "render_states",
    "rotate",
    "save_policy_file",
    "shipped_checkpoint",
]
