"""The evaluation harness's runner for Adroit, and the policy a runner spec names."""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from gpi.eval.episodes import DemoTaskRun, EpisodeRunnerBase, check_choice
from gpi.tasks.adroit.env import ADROIT_TASKS, _check_task, make_adroit_env
from gpi.tasks.adroit.experts import ExpertController
from gpi.tasks.adroit.generate import (
    adroit_task_of,
    default_adroit_demos,
    demo_seed_range,
    head,
    load_adroit_demos,
)
from gpi.tasks.adroit.policy import ADROIT_PRESETS, AdroitGPI

__all__ = ["STRICT_SUCCESS_STEPS", "AdroitEpisodeRunner", "AdroitRun", "adroit_policy"]

# the original environments' stricter rule: success on more than this many steps
STRICT_SUCCESS_STEPS = {"door": 25, "hammer": 25, "pen": 20, "relocate": 25}


@dataclass(frozen=True)
class AdroitRun(DemoTaskRun):
    """An Adroit run (`DemoTaskRun`): `policy` "gpi" or "expert"; `demos` None: the
    cached default set; `config`: AdroitConfig fields; `progress`: a bar while the
    default set is generated (the first time)."""

    progress: bool = False

    def __post_init__(self):
        super().__post_init__()
        _check_task(self.task)
        check_choice("policy", self.policy, ("gpi", "expert"))


def adroit_policy(spec: dict | AdroitRun):
    """The policy a run spec (`AdroitRun`) names, and what the results record of it:
    (policy, extra)."""
    spec = AdroitRun.of(spec)
    task = spec.task
    if spec.policy == "expert":
        return ExpertController(task), {}
    extra = {}
    path, n = spec.demos, spec.n_demos
    if path is not None:
        demos = load_adroit_demos(path)
        held = adroit_task_of(demos)
        if held != task:
            raise ValueError(f"--demos: {path} holds {held!r} demos, not {task!r}")
        if n is not None:
            demos = head(demos, min(n, demos.n_episodes))
        extra["demos"] = str(path)
    else:
        n = n or 1000
        demos = default_adroit_demos(task, n, progress=spec.progress)
        extra["demos"] = f"default: {n} expert episodes (sampled actions), env seeds from 0"
    seeds = demo_seed_range(demos)
    config = ADROIT_PRESETS[task].replace(**(spec.config or {}))
    policy = AdroitGPI(task, config).fit(demos)
    extra.update(
        n_demos=len(demos.observations),
        n_demo_states=demos.n_steps,
        demo_seeds=None if seeds is None else list(seeds),
    )
    return policy, extra


class AdroitEpisodeRunner(EpisodeRunnerBase):
    """The evaluation harness's runner for Adroit (`gpi.eval.harness.RUNNERS`).

    Episodes on env seeds, each run to the env's step limit (200).
    `success`: the env's `info["success"]` at any step (the rule D4RL-era papers
    report); `success_strict`: success on more than 25 steps (20 for Pen), the
    original environments' rule. Latency is the policy call alone (observation
    in, action out). Evaluation seeds that overlap the seeds the demos were
    generated from are refused (`check_seeds`).
    """

    Spec = AdroitRun

    def __init__(self, spec: dict | AdroitRun):
        spec = AdroitRun.of(spec)
        self.task = spec.task
        self.policy, self.extra = adroit_policy(spec)
        self.env = AdroitEpisodeEnv(spec.task, spec.render)
        self.strict = self.env.strict

    def demo_seeds(self):
        return self.extra.get("demo_seeds")

    def episode_controller(self):
        return self.policy

    def describe(self) -> dict:
        return {
            "task": "adroit",
            "result": {
                "adroit_task": self.task,
                "env_id": ADROIT_TASKS[self.task],
                "success_rule": "info['success'] at any step within the env's 200 steps",
                "strict_rule": f"info['success'] on more than {self.strict} of the 200 steps",
            },
            "policy": {**self.policy.to_dict(), **self.extra},
            "n_demo_states": self.extra.get("n_demo_states"),
            "policy_bytes": int(self.policy.nbytes),
        }



class AdroitEpisodeEnv:
    """One Adroit env under the episode loop: success is `info["success"]` on a step
    (the episode runs on to the env's 200-step limit); frames from its renderer."""

    n_envs = 1
    fps = 25

    def __init__(self, task: str, render: bool):
        if render:
            os.environ.setdefault("MUJOCO_GL", "egl")  # headless software rendering
        self.env = make_adroit_env(task, render_mode="rgb_array" if render else None)
        self.task, self.strict = task, STRICT_SUCCESS_STEPS[task]
        self.video_prefix = f"adroit_{task}_"

    def reset(self, i: int, seed: int) -> bool:
        self.obs, _ = self.env.reset(seed=seed)
        return False

    def observations(self) -> np.ndarray:
        return self.obs

    def step(self, action, active):
        self.obs, _, terminated, truncated, info = self.env.step(action)
        return None, [bool(info.get("success", False))], [terminated or truncated]

    def frame(self, i: int, controller, action) -> np.ndarray:
        return self.env.render()

    def record(self, i: int, stats, recorded: bool) -> dict:
        return {
            "max_reward": None,
            "success": stats.success_steps > 0,
            "success_strict": stats.success_steps > self.strict,
            "success_steps": stats.success_steps,
            "first_success_step": stats.first_success_step,
            "steps": stats.steps,
        }
