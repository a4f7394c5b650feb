"""Adroit Door's failed episodes sorted by cause: each failed seed of a results file
rerun with the same policy through the one episode loop (the evaluation's seeds and
policy streams), the hand, the latch and the door watched from the observation.

    python -m gpi.tasks.adroit.failures RESULTS.json [--demos FILE] --out CAUSES.json

Causes, in this order: the palm never came within 5 cm of the handle; it did, but the
latch never turned past 1 rad (the expert turns it to 1.6–1.9); the latch turned, but
the door was never pulled open to the success angle (1.35 rad). The rerun's outcome is
checked against the file's.
"""

from __future__ import annotations

import argparse
import json
from collections import Counter

import numpy as np

from gpi.eval.episodes import rerun_watched
from gpi.io import write_json
from gpi.tasks.adroit.policy import AdroitConfig
from gpi.tasks.adroit.runner import AdroitEpisodeRunner

__all__ = ["door_failure_causes", "door_failure_cause"]

# AdroitHandDoor-v1's observation: qpos[1:-2] (27), the latch, the door hinge, the
# palm (3), the handle (3), palm − handle (3), door open (±1)
LATCH, HINGE, PALM_HANDLE = 27, 28, slice(35, 38)
REACHED = 0.05  # m between the palm and the handle
TURNED = 1.0  # rad of latch
OPEN = 1.35  # rad of door hinge: the env's success


def door_failure_cause(palm_handle_min: float, latch_max: float, hinge_max: float) -> str:
    if palm_handle_min > REACHED:
        return "never reached the handle"
    if latch_max < TURNED:
        return "reached the handle, latch not turned"
    if hinge_max < OPEN:
        return "latch turned, door not pulled open"
    return "door opened, success not registered"


class _DoorWatch:
    def __init__(self):
        self.rows: list = []

    def __call__(self, episode_env, action, t: int) -> None:
        o = np.asarray(episode_env.obs, np.float64)
        self.rows.append((float(np.linalg.norm(o[PALM_HANDLE])), o[LATCH], o[HINGE]))

    def finish(self, episode_env) -> dict:
        R = np.asarray(self.rows)
        self.rows = []
        d, latch, hinge = float(R[:, 0].min()), float(R[:, 1].max()), float(R[:, 2].max())
        return {"cause": door_failure_cause(d, latch, hinge), "palm_handle_min_cm": 100 * d,
                "latch_max_rad": latch, "hinge_max_rad": hinge}  # fmt: skip


def door_failure_causes(results: dict, demos: str | None = None) -> dict:
    """Per failed episode of an Adroit Door results dict of GPI: its cause, the palm's
    nearest approach to the handle (cm), the latch's and the hinge's largest angles
    (rad); counts per cause. `demos`: the demo file (default: the one recorded)."""
    if results.get("adroit_task") != "door" or results["policy"].get("name") != "gpi":
        raise ValueError("results: not an Adroit Door results file of GPI")
    policy = results["policy"]
    config = AdroitConfig.recorded(policy)
    path = demos or policy.get("demos")
    if path is not None and str(path).startswith("default"):
        path = None
    runner = AdroitEpisodeRunner({"task": "door", "demos": path,
                                  "n_demos": policy.get("n_demos"), "config": config})  # fmt: skip
    failed = [(e["seed"], e["policy_seed"]) for e in results["per_episode"] if not e["success"]]
    watch = _DoorWatch()
    steps = results.get("max_steps") or 200  # the env's limit (older files record none)
    records = rerun_watched(runner, failed, steps, watch, watch.finish)
    rows = [{"seed": s, **r["_watch"], "rerun_success": bool(r["success"])}
            for (s, _), r in zip(failed, records)]  # fmt: skip
    return {"n_failures": len(rows),
            "counts": dict(Counter(r["cause"] for r in rows).most_common()),
            "reruns_agree": not any(r["rerun_success"] for r in rows),
            "episodes": rows}  # fmt: skip


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m gpi.tasks.adroit.failures",
                                description=__doc__.split("\n\n")[0])  # fmt: skip
    p.add_argument("results")
    p.add_argument("--demos", default=None, help="the demo file (default: the recorded one)")
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    with open(args.results) as f:
        out = door_failure_causes(json.load(f), args.demos)
    print(json.dumps(out["counts"]), f"(reruns agree: {out['reruns_agree']})")
    if args.out:
        write_json(args.out, out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
