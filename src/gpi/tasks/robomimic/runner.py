"""The evaluation harness's runner for robomimic's Lift, Can and Square (robosuite 1.5).

Episodes on episode seeds (the seed rule of `env.py`), each run until the
env's `_check_success()` holds or the 400-step horizon ends. Latency is the
policy call alone (the state vector in, the 7-D action out); the scripted
expert's calls read the simulator and are timed the same way.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gpi.baselines.diffusion import DiffusionPolicy, RecedingHorizonController
from gpi.control import ControllerBase
from gpi.data.robomimic import read_robomimic
from gpi.eval.episodes import DemoTaskRun, EpisodeRunnerBase, check_choice
from gpi.eval.protocols import GENERATION_SEEDS
from gpi.tasks.robomimic.env import (
    HORIZON,
    OBS_KEYS,
    ROBOMIMIC_ENVS,
    check_task,
    low_dim_obs,
    make_robomimic_env,
    reset_to_seed,
)
from gpi.tasks.robomimic.experts import ScriptedExpert
from gpi.tasks.robomimic.generate import DEFAULT_DEMOS, generate_robomimic_demos
from gpi.tasks.robomimic.policy import ArmGPI, ArmKNN, with_overrides

__all__ = [
    "POLICIES",
    "RobomimicEpisodeEnv",
    "RobomimicEpisodeRunner",
    "RobomimicRun",
    "default_demos_path",
    "load_arm_demos",
]

POLICIES = ("gpi", "knn", "expert", "dp")


def default_demos_path(task: str) -> Path:
    """Where the default scripted demos live: $GPI_DATA_DIR (or ~/.cache/gpi)/robomimic."""
    root = Path(os.environ.get("GPI_DATA_DIR") or Path.home() / ".cache" / "gpi")
    return root / "robomimic" / f"{task}_scripted_{DEFAULT_DEMOS[task]}.hdf5"


def load_arm_demos(task: str, path=None, n_demos: int | None = None, progress: bool = False):
    """(DemoSet, description): `path`, or the task's default scripted demos
    (`DEFAULT_DEMOS`, generated on first use as `gpi data generate robomimic` does), cut
    to the first `n_demos`."""

    if path is None:
        path = default_demos_path(task)
        if not path.exists():
            first, n = GENERATION_SEEDS["robomimic"].start, DEFAULT_DEMOS[task]
            generate_robomimic_demos(task, path, (first, first + 4 * n), n_keep=n,
                                     progress=progress)  # fmt: skip
    demos = read_robomimic(path, obs_keys=OBS_KEYS)
    name = demos.info["env_args"].get("env_name")
    if name != ROBOMIMIC_ENVS[task]:
        raise ValueError(f"--demos: {path} holds {name!r} demos, not {ROBOMIMIC_ENVS[task]!r}")
    if n_demos is not None:
        if not 1 <= n_demos <= demos.n_episodes:
            raise ValueError(f"--n-demos: expected 1..{demos.n_episodes}, got {n_demos}")
        demos = demos.head(n_demos, per_episode=("demos", "model_files"))
    return demos, str(path)


def _generation_seeds(demos) -> list[int] | None:
    gen = demos.info.get("gpi_generation")
    return list(gen["seeds"]) if isinstance(gen, dict) and "seeds" in gen else None


class _ExpertController(ControllerBase):
    """The scripted expert under the harness: it reads the simulator of the episode env
    it is bound to (its state and last observation), not the state vector."""

    def __init__(self, task: str, env: RobomimicEpisodeEnv):
        super().__init__()
        self.task, self.env = task, env
        self.expert = ScriptedExpert(task)

    def reset(self, seed=None, env_ids=None) -> None:
        self.expert.reset()

    def act(self, x: np.ndarray) -> np.ndarray:
        return self.expert.act(self.env.env, self.env.obs)

    def to_dict(self) -> dict:
        return {"name": "expert", "robomimic_task": self.task, "style": "fixed, no noise"}


class _DPController(ControllerBase):
    """A Diffusion Policy trained here (`gpi baseline train dp --robomimic`) under the
    harness: receding horizon on the low-dim state, commands clipped to [−1, 1]."""

    def __init__(self, checkpoint, sampler: str = "ddim10"):

        dp = DiffusionPolicy.load(checkpoint, sampler=sampler)
        if dp.config.action_dim != 7:
            raise ValueError(f"--checkpoint: {checkpoint} is not a robomimic DP (7-D actions)")
        self.dp, self.sampler = dp, sampler
        self.control = RecedingHorizonController(dp, low=-1.0, high=1.0)

    @property
    def queried(self) -> np.ndarray:
        return self.control.queried

    def reset(self, seed=None, env_ids=None) -> None:
        self.control.reset(seed=seed, env_ids=env_ids)

    def act(self, x: np.ndarray) -> np.ndarray:
        return self.control.act(x)

    @property
    def nbytes(self) -> int:
        return int(self.dp.nbytes)

    def to_dict(self) -> dict:
        dp = self.dp
        return {"name": "dp", "sampler": self.sampler, "config": dp.config.to_dict(),
                "label": "small Diffusion Policy trained here on the same demos",
                "trained_epochs": dp.trained_epochs, "train_seconds": dp.train_seconds,
                "parameters": dp.parameters}  # fmt: skip


class RobomimicEpisodeEnv:
    """One robosuite env under the episode loop: reset by the seed rule of `env.py`,
    the low-dim state as the observation, success `env._check_success()` (it ends
    the episode); frames: the agentview camera (with `render`)."""

    n_envs = 1
    fps = 20

    def __init__(self, task: str, kind: str, render: bool):
        self.env = make_robomimic_env(task, render=render)
        self.video_prefix = f"robomimic_{task}_{kind}_"

    def reset(self, i: int, seed: int) -> bool:
        self.obs = reset_to_seed(self.env, seed)
        return False

    def observations(self) -> np.ndarray:
        return low_dim_obs(self.obs)

    def step(self, action, active):
        self.obs, _, _, _ = self.env.step(action)
        success = [bool(self.env._check_success())]
        return None, success, success

    def frame(self, i: int, controller, action) -> np.ndarray:
        # robosuite's offscreen images are upside down (OpenGL's origin)
        return np.ascontiguousarray(self.obs["agentview_image"][::-1])

    def record(self, i: int, stats, recorded: bool) -> dict:
        return {"max_reward": None, "success": stats.success,
                "first_success_step": stats.first_success_step, "steps": stats.steps}  # fmt: skip


@dataclass(frozen=True)
class RobomimicRun(DemoTaskRun):
    """A robomimic run (`DemoTaskRun`): `policy` gpi | knn | expert | dp (`checkpoint`,
    `sampler`); `demos` None: the default scripted set; `config`: ArmConfig fields;
    `progress`: a bar while the default demos are generated."""

    checkpoint: str | None = None
    sampler: str = "ddim10"
    progress: bool = False

    def __post_init__(self):
        super().__post_init__()
        check_task(self.task)
        check_choice("policy", self.policy, POLICIES)
        if self.policy == "dp" and not self.checkpoint:
            raise ValueError("policy 'dp': --checkpoint DIR (from `gpi baseline train dp`)")


class RobomimicEpisodeRunner(EpisodeRunnerBase):
    """The evaluation harness's runner for robomimic, built from a `RobomimicRun`."""

    Spec = RobomimicRun

    def __init__(self, spec: dict | RobomimicRun):
        spec = RobomimicRun.of(spec)
        task, kind = spec.task, spec.policy
        self.task, self.kind = task, kind
        self.extra: dict = {}
        self.env = RobomimicEpisodeEnv(task, kind, spec.render)
        if kind == "expert":
            self.policy = _ExpertController(task, self.env)
        elif kind == "dp":
            self.policy = _DPController(spec.checkpoint, spec.sampler)
            self.extra = {"checkpoint": str(spec.checkpoint)}
        else:
            demos, path = load_arm_demos(task, spec.demos, spec.n_demos,
                                         progress=spec.progress)  # fmt: skip
            config = with_overrides(task, spec.config)
            self.policy = (ArmGPI if kind == "gpi" else ArmKNN)(task, config).fit(demos)
            self.extra = {
                "demos": path,
                "n_demos": demos.n_episodes,
                "n_demo_states": demos.n_steps,
                "demo_seeds": _generation_seeds(demos),
                "demo_source": (demos.info.get("gpi_generation") or {}).get("source"),
            }

    def demo_seeds(self):
        return self.extra.get("demo_seeds")

    def episode_controller(self):
        return self.policy

    def describe(self) -> dict:
        return {
            "task": "robomimic",
            "max_steps": HORIZON,
            "result": {
                "robomimic_task": self.task,
                "env_id": ROBOMIMIC_ENVS[self.task],
                "simulator": "robosuite 1.5, Panda, OSC_POSE delta, 20 Hz",
                "success_rule": "env._check_success() at any step within the horizon",
                "state": list(OBS_KEYS),
            },
            "policy": {**self.policy.to_dict(), **self.extra},
            "n_demo_states": self.extra.get("n_demo_states"),
            "policy_bytes": int(self.policy.nbytes),
        }

