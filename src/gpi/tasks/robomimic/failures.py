"""Square's failed episodes sorted by cause: each failed seed of a results file rerun
with the same policy, the nut and the peg watched.

    python -m gpi.tasks.robomimic.failures RESULTS.json DEMOS.hdf5 --out CAUSES.json

Causes, in this order: the nut never lifted 3 cm above where it settled (step 10, the
arm still approaching), with whether the gripper ever closed; at the end, the nut on
the peg's top but not down (within 2 cm of the peg's axis, above the table); the nut
still held (within 10 cm of the eef, above the table) but not over the peg; the nut
dropped elsewhere. The rerun is the evaluation's own: the one episode loop, the same
seed rule and policy streams, the same policy; its outcome is checked against the
file's.
"""

from __future__ import annotations

import argparse
import json
from collections import Counter

import numpy as np

from gpi.eval.episodes import rerun_watched
from gpi.io import write_json
from gpi.tasks.robomimic.policy import ArmConfig
from gpi.tasks.robomimic.runner import RobomimicEpisodeRunner

__all__ = ["square_failure_causes"]

LIFT = 0.03  # m above the settled nut: lifted
ON_PEG = 0.02  # m from the peg's axis: over it
HELD = 0.10  # m from the eef: in the hand


def _cause(lifted: bool, nut, peg, eef, z0: float) -> str:
    up = nut[2] > z0 + 0.02
    if not lifted:
        return "nut never lifted"
    if np.linalg.norm(nut[:2] - peg[:2]) < ON_PEG and up:
        return "nut on the peg's top, not down"
    if np.linalg.norm(eef - nut) < HELD and up:
        return "nut held, not over the peg"
    return "nut dropped beside the peg"


class _SquareWatch:
    """The nut's lift (from where it settled at step 10), whether the gripper closed."""

    def __init__(self):
        self.z0, self.lifted, self.closed, self.top = None, False, 0, 0.0

    def __call__(self, episode_env, action, t: int) -> None:
        env = episode_env.env
        nut = env.sim.data.body_xpos[env.obj_body_id["SquareNut"]].copy()
        if t == 10:
            self.z0 = nut[2]
        if self.z0 is not None:
            self.top = max(self.top, nut[2] - self.z0)
            self.lifted = self.lifted or nut[2] > self.z0 + LIFT
            self.closed += int(action[-1] > 0)

    def finish(self, episode_env) -> dict:
        env = episode_env.env
        nut = env.sim.data.body_xpos[env.obj_body_id["SquareNut"]].copy()
        peg = env.sim.data.body_xpos[env.peg1_body_id].copy()
        eef = np.asarray(episode_env.obs["robot0_eef_pos"], np.float64)
        out = {"cause": _cause(self.lifted, nut, peg, eef, self.z0),
               "gripper_closed_steps": self.closed, "max_lift_mm": 1e3 * self.top,
               "final_peg_distance_mm": 1e3 * float(np.linalg.norm(nut[:2] - peg[:2]))}  # fmt: skip
        self.__init__()  # the next episode
        return out


def square_failure_causes(results: dict, demos: str) -> dict:
    """Per failed episode of `results` (a robomimic Square results dict): its cause,
    whether the gripper ever closed, the nut's highest lift (mm) and its final
    distance from the peg's axis (mm); counts per cause. The failures are rerun
    through the one episode loop (the evaluation's seeds and policy streams); each
    rerun's outcome is recorded beside (`rerun_success`, `reruns_agree`)."""
    if results.get("robomimic_task") != "square":
        raise ValueError("results: not a robomimic Square results file")
    config = results["policy"]
    keep = ArmConfig.recorded(config)  # the recorded configuration, GPI's included
    runner = RobomimicEpisodeRunner({"task": "square", "demos": demos,
                                     "n_demos": config.get("n_demos"), "config": keep})  # fmt: skip
    failed = [(e["seed"], e["policy_seed"]) for e in results["per_episode"] if not e["success"]]
    watch = _SquareWatch()
    records = rerun_watched(runner, failed, results["max_steps"], watch, watch.finish)
    rows = [{"seed": s, **r["_watch"], "rerun_success": bool(r["success"])}
            for (s, _), r in zip(failed, records)]  # fmt: skip
    counts = Counter(r["cause"] for r in rows)
    never = [r for r in rows if r["cause"] == "nut never lifted"]
    return {
        "results": results.get("protocol"),
        "n_failures": len(rows),
        "counts": dict(counts.most_common()),
        "never_lifted_never_closed": sum(r["gripper_closed_steps"] == 0 for r in never),
        "reruns_agree": not any(r["rerun_success"] for r in rows),
        "episodes": rows,
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("results")
    p.add_argument("demos")
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    with open(args.results) as f:
        out = square_failure_causes(json.load(f), args.demos)
    write_json(args.out, out)
    print(json.dumps(out["counts"]), f"(never closed: {out['never_lifted_never_closed']})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
