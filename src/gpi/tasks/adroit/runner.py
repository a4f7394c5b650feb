"""The evaluation harness's runner for Adroit, and the policy a runner spec names."""

from __future__ import annotations

from gpi.tasks.adroit.env import ADROIT_TASKS, _check_task, make_adroit_env
from gpi.tasks.adroit.experts import ExpertController
from gpi.tasks.adroit.generate import default_adroit_demos, demo_seed_range, load_adroit_demos
from gpi.tasks.adroit.policy import ADROIT_PRESETS, AdroitGPI

__all__ = ["STRICT_SUCCESS_STEPS", "AdroitEpisodeRunner", "adroit_policy"]

# the original environments' stricter rule: success on more than this many steps
STRICT_SUCCESS_STEPS = {"door": 25, "hammer": 25, "pen": 20, "relocate": 25}


def adroit_policy(spec: dict):
    """The policy a spec names, and what the results record of it: (policy, extra).

    spec: {"task", "policy": "gpi" | "expert", "demos": a demonstration file or
    None (the cached default set), "n_demos": None or N (the first N), "config":
    AdroitConfig fields changed from the task's preset, "progress": a bar while the
    default set is generated (the first time)}."""
    from dataclasses import replace

    task = spec["task"]
    if spec.get("policy", "gpi") == "expert":
        return ExpertController(task), {}
    extra = {}
    path, n = spec.get("demos"), spec.get("n_demos")
    if path is not None:
        demos = load_adroit_demos(path)
        if demos.task != task:
            raise ValueError(f"--demos: {path} holds {demos.task!r} demos, not {task!r}")
        if n is not None:
            demos = demos.head(min(n, len(demos.observations)))
        extra["demos"] = str(path)
    else:
        n = n or 1000
        demos = default_adroit_demos(task, n, progress=bool(spec.get("progress")))
        extra["demos"] = f"default: {n} expert episodes (sampled actions), env seeds from 0"
    seeds = demo_seed_range(demos)
    config = replace(ADROIT_PRESETS[task], **(spec.get("config") or {}))
    policy = AdroitGPI(task, config).fit(demos)
    extra.update(
        n_demos=len(demos.observations),
        n_demo_states=demos.n_steps,
        demo_seeds=None if seeds is None else list(seeds),
    )
    return policy, extra


class AdroitEpisodeRunner:
    """The evaluation harness's runner for Adroit (`gpi.eval.harness.RUNNERS`).

    Episodes on env seeds, each run to the env's step limit (200).
    `success`: the env's `info["success"]` at any step (the rule D4RL-era papers
    report); `success_strict`: success on more than 25 steps (20 for Pen), the
    original environments' rule. Latency is the policy call alone (observation
    in, action out). Evaluation seeds that overlap the seeds the demos were
    generated from are refused (`check_seeds`).
    """

    def __init__(self, spec: dict):
        task = spec["task"]
        _check_task(task)
        self.task = task
        self.policy, self.extra = adroit_policy(spec)
        render = bool(spec.get("render"))
        if render:
            import os

            os.environ.setdefault("MUJOCO_GL", "egl")  # headless software rendering
        self.env = make_adroit_env(task, render_mode="rgb_array" if render else None)
        self.strict = STRICT_SUCCESS_STEPS[task]
        self._warm = False

    def check_seeds(self, seeds: tuple[int, int]) -> None:
        from gpi.eval.harness import check_demo_seed_overlap

        check_demo_seed_overlap(seeds, self.extra.get("demo_seeds"))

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

    def run_batch(self, jobs: list, max_steps: int) -> dict:
        import time

        env, policy = self.env, self.policy
        if not self._warm:  # compiled kernels, not timed
            obs, _ = env.reset(seed=jobs[0][0])
            for _ in range(3):
                policy.act(obs)
            self._warm = True
        episodes, call_us = [], []
        for seed, _policy_seed, video in jobs:
            obs, _ = env.reset(seed=seed)
            policy.reset(seed=seed)
            frames = [] if video is not None else None
            ok_steps, first, steps, done = 0, None, 0, False
            while not done and steps < max_steps:
                t = time.perf_counter()
                action = policy.act(obs)
                call_us.append((time.perf_counter() - t) * 1e6)
                obs, _, terminated, truncated, info = env.step(action)
                steps += 1
                if info.get("success", False):
                    ok_steps += 1
                    first = steps if first is None else first
                if frames is not None:
                    frames.append(env.render())
                done = terminated or truncated
            episode = {
                "max_reward": None,
                "success": ok_steps > 0,
                "success_strict": ok_steps > self.strict,
                "success_steps": ok_steps,
                "first_success_step": first,
                "steps": steps,
            }
            if frames is not None:
                from pathlib import Path

                from gpi.eval.video import write_mp4

                tag = "success" if ok_steps > 0 else "fail"
                name = f"adroit_{self.task}_seed{seed}_{tag}.mp4"
                episode["_video"] = str(write_mp4(Path(video).parent / name, frames, 25))
            episodes.append(episode)
        return {"episodes": episodes, "call_us": call_us}
