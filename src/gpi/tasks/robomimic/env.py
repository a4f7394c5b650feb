"""robosuite 1.5 for robomimic's tasks: the env, the seed rule, observations, success.

The controller is robomimic's (v1.5 datasets): the composite BASIC controller
with the arm on OSC_POSE, delta input in the robot base frame (axis-aligned
with the world in these scenes), one action unit = 5 cm and 0.5 rad, the
gripper command −1 open … +1 closed; 20 Hz; object-state observations.

Seed rule (protocols.md, "robomimic"): episode seed s sets the env's own
generator `env.rng` to the state of `numpy.random.default_rng(s)` in place
(the placement sampler holds that same generator), then `env.reset()`; the
object placement and the arm's initial joint noise are its first draws.

Needs the `robomimic` extra and robosuite 1.5.2 (installed without its
dependencies; README, "Robomimic").
"""

from __future__ import annotations

import json

import numpy as np

__all__ = [
    "ROBOMIMIC_ENVS",
    "HORIZON",
    "POS_SCALE",
    "ROT_SCALE",
    "OBS_KEYS",
    "controller_config",
    "env_args",
    "make_robomimic_env",
    "reset_to_seed",
    "reset_to_state",
    "low_dim_obs",
    "check_task",
]

ROBOMIMIC_ENVS = {"lift": "Lift", "can": "PickPlaceCan", "square": "NutAssemblySquare"}
HORIZON = 400  # robomimic's rollout horizon for the three tasks
CONTROL_FREQ = 20
POS_SCALE = 0.05  # metres per action unit (the controller's output_max)
ROT_SCALE = 0.5  # radians per action unit
OBS_KEYS = ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object")
# robosuite's env kwargs for the robomimic low-dim setting (no cameras)
_ENV_KWARGS = {
    "robots": ["Panda"],
    "has_renderer": False,
    "has_offscreen_renderer": False,
    "use_camera_obs": False,
    "use_object_obs": True,
    "reward_shaping": False,
    "control_freq": CONTROL_FREQ,
    "ignore_done": True,
}
_NEEDS = (
    "robosuite 1.5.2 is not installed: `pip install 'gpi-imitation[robomimic]'` and then "
    "`pip install --no-deps robosuite==1.5.2` (its declared dependency mink pins numpy 1.x; "
    "nothing gpi uses needs mink), with mujoco < 3.10 (robosuite 1.5.2 breaks on newer)"
)


def check_task(task: str) -> None:
    if task not in ROBOMIMIC_ENVS:
        raise ValueError(f"task: expected one of {sorted(ROBOMIMIC_ENVS)}, got {task!r}")


def _quiet(record) -> bool:
    """robosuite logs warnings on import and construction about parts gpi does not use
    (other robots, mink IK, a private macro file): keep its errors only."""
    return record.levelno >= 40


def _robosuite():
    import logging

    logger = logging.getLogger("robosuite_logs")
    if _quiet not in logger.filters:
        logger.addFilter(_quiet)  # a filter, as robosuite resets the level on import
    try:
        import robosuite
    except ImportError as exc:
        raise ImportError(f"{_NEEDS} ({exc})") from None
    if not robosuite.__version__.startswith("1.5"):
        raise ImportError(f"robosuite {robosuite.__version__}: gpi needs 1.5.x. {_NEEDS}")
    return robosuite


def controller_config() -> dict:
    """robosuite 1.5's BASIC composite controller for the Panda (arm: OSC_POSE, delta)."""
    _robosuite()
    from robosuite.controllers import load_composite_controller_config

    return load_composite_controller_config(controller="BASIC", robot="Panda")


def env_args(task: str) -> dict:
    """robomimic's `env_args` for `task` (what `data.attrs['env_args']` stores)."""
    check_task(task)
    import robosuite

    kwargs = {**_ENV_KWARGS, "controller_configs": controller_config(), "horizon": HORIZON}
    return {
        "env_name": ROBOMIMIC_ENVS[task],
        "type": 1,  # robomimic's EnvType.ROBOSUITE_TYPE
        "env_version": robosuite.__version__,
        "env_kwargs": json.loads(json.dumps(kwargs)),
    }


def make_robomimic_env(task: str, render: bool = False, size: int = 256):
    """The robosuite env of `task`, robomimic's settings; `render`: offscreen frames
    from the front view (MUJOCO_GL=egl unless set)."""
    check_task(task)
    suite = _robosuite()
    kwargs = {**_ENV_KWARGS, "controller_configs": controller_config(), "horizon": HORIZON}
    if render:
        import os

        os.environ.setdefault("MUJOCO_GL", "egl")
        kwargs.update(
            has_offscreen_renderer=True, use_camera_obs=True, camera_names="agentview",
            camera_heights=size, camera_widths=size,
        )  # fmt: skip
    return suite.make(ROBOMIMIC_ENVS[task], **kwargs)


def reset_to_seed(env, seed: int) -> dict:
    """Reset with episode seed `seed` (the rule above); returns robosuite's obs dict."""
    state = np.random.default_rng(int(seed)).bit_generator.state
    env.rng.bit_generator.state = state  # in place: the placement sampler shares env.rng
    return env.reset()


def reset_to_state(env, state: np.ndarray, model_file: str | None = None) -> dict:
    """Put the sim in a stored flattened MuJoCo state (robomimic's `reset_to`):
    reload `model_file` (an MJCF string) first when given."""
    if model_file:
        env.reset()
        env.reset_from_xml_string(model_file)
        env.sim.reset()
    env.sim.set_state_from_flattened(np.asarray(state, np.float64))
    env.sim.forward()
    # the controller's goal follows the arm, or a stale goal pulls it on the first step
    for robot in env.robots:
        for part in robot.composite_controller.part_controllers.values():
            # re-read the arm from the new state, aim there, and take its joints as the
            # nullspace posture (what a reset to this state would have set)
            part.update(force=True)
            part.initial_joint = np.array(part.joint_pos)
            part.reset_goal()
    return env._get_observations(force_update=True)


def low_dim_obs(obs: dict, keys=OBS_KEYS) -> np.ndarray:
    """The state GPI sees: the `keys` of robosuite's obs dict ("object" is its
    object-state), concatenated."""
    return np.concatenate([np.asarray(obs["object-state" if k == "object" else k], np.float64)
                           for k in keys])  # fmt: skip
