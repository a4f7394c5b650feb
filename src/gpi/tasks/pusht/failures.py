"""PushT's failed episodes sorted by cause: each failed seed of a results file rerun with
the same policy (the evaluation's own runner, seed rule and policy stream), its states
recorded.

    python -m gpi.tasks.pusht.failures RESULTS.json --out CAUSES.json

Causes, in this order: the block never moved toward the goal (max reward under
0.5); the block near the goal (max reward ≥ 0.97: coverage within 3% of success)
and, over the last 100 steps, the pusher circling it (an agent path of 1,000 px or
more) or holding still; else the block pushed but not near the goal. The rerun's
outcome is checked against the file's.
"""

from __future__ import annotations

import argparse
import json
from collections import Counter

import numpy as np

from gpi.io import write_json
from gpi.tasks.pusht.runner import PushTEpisodeRunner

__all__ = ["pusht_failure_causes", "failure_cause"]

NEAR_GOAL = 0.97  # max reward: the block within 3% coverage of success
CIRCLING_PX = 1000.0  # agent path over the last 100 steps
FAR = 0.5
TAIL = 100


def failure_cause(max_reward: float, agent_path_px: float) -> str:
    if max_reward < FAR:
        return "block never near the goal (max reward < 0.5)"
    if max_reward >= NEAR_GOAL:
        if agent_path_px >= CIRCLING_PX:
            return "near the goal, then the pusher circles the block"
        return "near the goal, then the pusher holds still"
    return "block pushed, not near the goal"


def pusht_failure_causes(results: dict) -> dict:
    """Per failed episode of `results` (a PushT state results dict of GPI): its cause,
    max reward, the agent's path and span over the last 100 steps, and the block's
    final distance (px) and angle (deg) from the goal; counts per cause."""
    policy = results.get("policy") or {}
    gpi_on_states = policy.get("name") == "gpi" and policy.get("obs") == "state"
    if results.get("task") != "pusht" or not gpi_on_states:
        raise ValueError("results: not a PushT results file of GPI on states")
    # what the runner recorded beside the policy, at the results' top level
    # (`build_results`): gym-pusht's own reset (the lerobot protocol), the I/O dtype
    spec = {"config": policy["config"], "data": None if policy.get("data") == "embedded"
            else policy.get("data"), "record": ["states"],
            "reset": "env" if results.get("reset_rule") else "dp"}  # fmt: skip
    if results.get("io_dtype"):
        spec["io_dtype"] = results["io_dtype"]
    for key in ("demos", "demo_episodes", "extra_episodes"):
        if policy.get(key) is not None:
            spec[key] = policy[key]
    if policy.get("extra_demos"):
        spec["extra_demos"] = policy["extra_demos"]
    failed = [e for e in results["per_episode"] if not e["success"]]
    runner = PushTEpisodeRunner(spec)
    jobs = [(e["seed"], e.get("policy_seed", 0), None) for e in failed]
    replay = runner.run_batch(jobs, results.get("max_steps") or 300)["episodes"]
    goal = np.array([256.0, 256.0, np.pi / 4])
    rows = []
    for e, r in zip(failed, replay):
        S = np.asarray(r["_states"], np.float64)
        tail = S[-TAIL:]
        path = float(np.linalg.norm(np.diff(tail[:, :2], axis=0), axis=1).sum())
        angle = float(np.degrees(abs((S[-1, 4] - goal[2] + np.pi) % (2 * np.pi) - np.pi)))
        rows.append({
            "seed": e["seed"],
            "policy_seed": e.get("policy_seed", 0),
            "cause": failure_cause(e["max_reward"], path),
            "max_reward": e["max_reward"],
            "agent_path_last100_px": path,
            "agent_span_last100_px": float(np.ptp(tail[:, :2], axis=0).max()),
            "final_block_distance_px": float(np.linalg.norm(S[-1, 2:4] - goal[:2])),
            "final_block_angle_deg": angle,
            "rerun_success": bool(r["success"]),
            "rerun_max_reward": r["max_reward"],
        })  # fmt: skip
    counts = Counter(r["cause"] for r in rows)
    return {
        "results": results.get("protocol"),
        "policy": {k: policy.get(k) for k in ("preset", "config", "demos", "extra_demos")},
        "n_episodes": results.get("n_episodes"),
        "n_failures": len(rows),
        "counts": dict(counts.most_common()),
        "reruns_agree": all(
            not r["rerun_success"] and r["rerun_max_reward"] == r["max_reward"] for r in rows
        ),  # fmt: skip
        "episodes": rows,
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("results")
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    with open(args.results) as f:
        out = pusht_failure_causes(json.load(f))
    write_json(args.out, out)
    print(json.dumps(out["counts"]), f"(reruns agree: {out['reruns_agree']})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
