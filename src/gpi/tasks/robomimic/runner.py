"""The evaluation harness's runner for robomimic's Lift, Can and Square (robosuite 1.5).

Episodes on episode seeds (the seed rule of `env.py`), each run until the
env's `_check_success()` holds or the 400-step horizon ends. Latency is the
policy call alone (the state vector in, the 7-D action out); the scripted
expert's calls read the simulator and are timed the same way.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from gpi.tasks.robomimic.env import (
    HORIZON,
    OBS_KEYS,
    ROBOMIMIC_ENVS,
    check_task,
    low_dim_obs,
    make_robomimic_env,
    reset_to_seed,
)

__all__ = ["POLICIES", "RobomimicEpisodeRunner", "default_demos_path", "load_arm_demos"]

POLICIES = ("gpi", "knn", "expert", "dp")
DEFAULT_DEMOS = 300


def default_demos_path(task: str) -> Path:
    """Where the default scripted demos live: $GPI_DATA_DIR (or ~/.cache/gpi)/robomimic."""
    root = Path(os.environ.get("GPI_DATA_DIR") or Path.home() / ".cache" / "gpi")
    return root / "robomimic" / f"{task}_scripted_{DEFAULT_DEMOS}.hdf5"


def load_arm_demos(task: str, path=None, n_demos: int | None = None, progress: bool = False):
    """(DemoSet, description): `path`, or the default 300 scripted demos (generated
    on first use, `gpi data generate robomimic`), cut to the first `n_demos`."""
    from gpi.data.robomimic import read_robomimic
    from gpi.eval.protocols import GENERATION_SEEDS

    if path is None:
        path = default_demos_path(task)
        if not path.exists():
            from gpi.tasks.robomimic.generate import generate_robomimic_demos

            first = GENERATION_SEEDS["robomimic"].start
            generate_robomimic_demos(task, path, (first, first + 4 * DEFAULT_DEMOS),
                                     n_keep=DEFAULT_DEMOS, progress=progress)  # fmt: skip
    demos = read_robomimic(path, obs_keys=OBS_KEYS)
    name = demos.info["env_args"].get("env_name")
    if name != ROBOMIMIC_ENVS[task]:
        raise ValueError(f"--demos: {path} holds {name!r} demos, not {ROBOMIMIC_ENVS[task]!r}")
    if n_demos is not None:
        if not 1 <= n_demos <= demos.n_episodes:
            raise ValueError(f"--n-demos: expected 1..{demos.n_episodes}, got {n_demos}")
        demos = _head(demos, n_demos)
    return demos, str(path)


def _head(demos, n: int):
    from gpi.data.types import DemoSet

    info = dict(demos.info)
    for key in ("demos", "model_files"):
        info[key] = info[key][:n]
    return DemoSet(
        observations=demos.observations[:n], actions=demos.actions[:n], format=demos.format,
        path=demos.path, extras={k: v[:n] for k, v in demos.extras.items()}, info=info,
    )  # fmt: skip


def _generation_seeds(demos) -> list[int] | None:
    gen = demos.info.get("gpi_generation")
    return list(gen["seeds"]) if isinstance(gen, dict) and "seeds" in gen else None


class _ExpertController:
    """The scripted expert under the harness: it reads the simulator it is bound to."""

    def __init__(self, task: str):
        from gpi.tasks.robomimic.experts import ScriptedExpert

        self.task = task
        self.expert = ScriptedExpert(task)
        self.env = self.obs = None

    def reset(self, seed=None, env_ids=None) -> None:
        self.expert.reset()

    def act(self, x: np.ndarray) -> np.ndarray:
        return self.expert.act(self.env, self.obs)

    @property
    def nbytes(self) -> int:
        return 0

    def to_dict(self) -> dict:
        return {"name": "expert", "robomimic_task": self.task, "style": "fixed, no noise"}


class _DPController:
    """A Diffusion Policy trained here (`gpi baseline train dp --robomimic`) under the
    harness: receding horizon on the low-dim state, commands clipped to [−1, 1]."""

    def __init__(self, checkpoint, sampler: str = "ddim10"):
        from gpi.baselines.diffusion import DiffusionPolicy, RecedingHorizonController

        dp = DiffusionPolicy.load(checkpoint, sampler=sampler)
        if dp.config.action_dim != 7:
            raise ValueError(f"--checkpoint: {checkpoint} is not a robomimic DP (7-D actions)")
        self.dp, self.sampler = dp, sampler
        self.control = RecedingHorizonController(dp, low=-1.0, high=1.0)
        self.trained = {"trained_epochs": dp.trained_epochs, "train_seconds": dp.train_seconds,
                        "parameters": dp.parameters}  # fmt: skip

    def reset(self, seed=None, env_ids=None) -> None:
        self.control.reset(seed=seed)

    def act(self, x: np.ndarray) -> np.ndarray:
        return self.control.act(x)

    @property
    def nbytes(self) -> int:
        return int(self.dp.nbytes)

    def to_dict(self) -> dict:
        return {"name": "dp", "sampler": self.sampler, "config": self.dp.config.to_dict(),
                "label": "small Diffusion Policy trained here on the same demos"}  # fmt: skip


class RobomimicEpisodeRunner:
    """spec: {"task", "policy": gpi | knn | expert | dp ("checkpoint", "sampler"),
    "demos": a robomimic HDF5 or None
    (the default scripted set), "n_demos", "config": ArmConfig fields changed from
    the task's preset, "render": frames for videos, "progress"}."""

    def __init__(self, spec: dict):
        from gpi.tasks.robomimic.policy import ArmGPI, ArmKNN, with_overrides

        task = spec["task"]
        check_task(task)
        kind = spec.get("policy", "gpi")
        if kind not in POLICIES:
            raise ValueError(f"policy: expected one of {POLICIES}, got {kind!r}")
        self.task, self.kind = task, kind
        self.extra: dict = {}
        if kind == "expert":
            self.policy = _ExpertController(task)
        elif kind == "dp":
            self.policy = _DPController(spec["checkpoint"], spec.get("sampler", "ddim10"))
            self.extra = {"checkpoint": str(spec["checkpoint"]), **self.policy.trained}
        else:
            demos, path = load_arm_demos(task, spec.get("demos"), spec.get("n_demos"),
                                         progress=bool(spec.get("progress")))  # fmt: skip
            config = with_overrides(task, spec.get("config"))
            self.policy = (ArmGPI if kind == "gpi" else ArmKNN)(task, config).fit(demos)
            self.extra = {
                "demos": path,
                "n_demos": demos.n_episodes,
                "n_demo_states": demos.n_steps,
                "demo_seeds": _generation_seeds(demos),
                "demo_source": (demos.info.get("gpi_generation") or {}).get("source"),
            }
        self.render = bool(spec.get("render"))
        self.env = make_robomimic_env(task, render=self.render)
        self._warm = False

    def check_seeds(self, seeds: tuple[int, int]) -> None:
        from gpi.eval.harness import check_demo_seed_overlap

        check_demo_seed_overlap(seeds, self.extra.get("demo_seeds"))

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

    def run_batch(self, jobs: list, max_steps: int) -> dict:
        env, policy = self.env, self.policy
        expert = isinstance(policy, _ExpertController)
        if expert:
            policy.env = env
        if not self._warm and not expert:  # compiled kernels, not timed
            obs = reset_to_seed(env, jobs[0][0])
            for _ in range(3):
                policy.act(low_dim_obs(obs))
            self._warm = True
        episodes, call_us = [], []
        for seed, _policy_seed, video in jobs:
            obs = reset_to_seed(env, seed)
            policy.reset(seed=seed)
            frames = [] if video is not None else None
            first, steps = None, 0
            while steps < max_steps:
                x = low_dim_obs(obs)
                if expert:
                    policy.obs = obs
                t = time.perf_counter()
                action = policy.act(x)
                call_us.append((time.perf_counter() - t) * 1e6)
                obs, _, _, _ = env.step(action)
                steps += 1
                if frames is not None:
                    # robosuite's offscreen images are upside down (OpenGL's origin)
                    frames.append(np.ascontiguousarray(obs["agentview_image"][::-1]))
                if env._check_success():
                    first = steps
                    break
            episode = {
                "max_reward": None,
                "success": first is not None,
                "first_success_step": first,
                "steps": steps,
            }
            if frames is not None:
                from gpi.eval.video import write_mp4

                tag = "success" if first is not None else "fail"
                name = f"robomimic_{self.task}_{self.kind}_seed{seed}_{tag}.mp4"
                episode["_video"] = str(write_mp4(Path(video).parent / name, frames, 20))
            episodes.append(episode)
        return {"episodes": episodes, "call_us": call_us}
