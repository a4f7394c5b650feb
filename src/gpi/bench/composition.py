"""The composition options (issue 40) on PushT at both presets: one evaluation per
candidate, on the tune seeds to choose and on heldout to report.

    python -m gpi.bench.composition --demos human --protocol tune --json OUT.json
    python -m gpi.bench.composition --demos default --protocol heldout \
        --candidates preset,mode --json OUT.json

`--demos human`: the 206 human demos from the `tuned` preset; `default`: human +
generated demos from the `generated` preset (`gpi eval pusht`'s default). Each
candidate changes the preset's fields: mode-seeking composition (`composition
"mode"`, two agreement cosines), commitment with a margin (`commit_margin`), stall
escape (`stall_steps` …), and `gpi tune`'s optimum from a new user's declaration
(`opt`: docs/sweeps/pusht_declared_tuned.toml), alone and with each option. Per
candidate: success, average max reward, the episodes below 0.5 max reward, the mean
dominant-demo switches and stalls per episode, and every episode's outcome.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from gpi.eval.harness import evaluate
from gpi.io import write_json
from gpi.tasks.pusht.config import PUSHT_PRESETS
from gpi.tasks.pusht.protocols import PUSHT_PROTOCOLS

__all__ = ["CANDIDATES", "composition_study"]

# `gpi tune`'s optimum from the new user's PushT declaration (docs/own-robot.md)
OPT = {"frame": "object", "w_agent": 1.0, "w_block": 1.0, "w_angle": 1.0, "k": 5,
       "beta": 3.0, "lambda1": 2.0, "lambda2": 1.0, "stop_at_end": True,
       "suppress_steps": 4}  # fmt: skip
# a stall: over 20 steps the agent moved less than 2% of what the actions asked
STALL = {"stall_steps": 20, "stall_ratio": 0.02, "stall_exclude_steps": 30, "stall_window": 10}
MODE = {"composition": "mode", "mode_agreement": 0.5}
CANDIDATES = {
    "preset": {},
    "mode": MODE,
    "mode0.8": {"composition": "mode", "mode_agreement": 0.8},
    "commit0.1": {"commit_margin": 0.1},
    "commit0.2": {"commit_margin": 0.2},
    "commit0.5": {"commit_margin": 0.5},
    "commit1": {"commit_margin": 1.0},
    "mode+commit0.2": {**MODE, "commit_margin": 0.2},
    "stall": STALL,
    "opt": OPT,
    "opt+mode": {**OPT, **MODE},
    "opt+commit0.1": {**OPT, "commit_margin": 0.1},
    "opt+commit0.2": {**OPT, "commit_margin": 0.2},
    "opt+commit0.5": {**OPT, "commit_margin": 0.5},
    "opt+stall": {**OPT, **STALL},
}
DEMOS = {"human": ("tuned", "human"), "default": ("generated", "human+generated")}


def composition_study(demos: str, protocol: str, candidates=None, workers: int = 2,
                      obs: str = "state") -> dict:  # fmt: skip
    """{candidate: its row} on `protocol`'s seeds (see the module); `obs` "pixels": the
    block's pose from the top image (the segment encoder), the same policies."""
    preset, which = DEMOS[demos]
    seeds = PUSHT_PROTOCOLS[protocol].seeds
    names = list(candidates or CANDIDATES)
    unknown = sorted(set(names) - set(CANDIDATES))
    if unknown:
        raise ValueError(f"candidates: unknown {unknown}; known: {list(CANDIDATES)}")
    rows = {}
    for name in names:
        t = time.perf_counter()
        cfg = PUSHT_PRESETS[preset].replace(**CANDIDATES[name])
        spec = {"config": cfg.to_dict(), "demos": which}
        if obs == "pixels":
            spec.update(obs="pixels", encoder="segment")
        r = evaluate("pusht", spec, seeds, protocol=protocol, progress=False, workers=workers)
        pe = r["per_episode"]
        rows[name] = {
            "changes": CANDIDATES[name],
            "config": cfg.to_dict(),
            "pc_success": r["pc_success"],
            "pc_success_ci95": r.get("pc_success_ci95"),
            "avg_max_reward": r["avg_max_reward"],
            "below_half": [e["seed"] for e in pe if e["max_reward"] < 0.5],
            "dominant_switches": float(np.mean([e.get("dominant_switches", 0) for e in pe])),
            "stalls": float(np.mean([e.get("stalls", 0) for e in pe])),
            "wall_s": time.perf_counter() - t,
            "per_episode": [{k: e[k] for k in ("seed", "success", "max_reward", "steps")}
                            for e in pe],  # fmt: skip
        }
        row = rows[name]
        print(f"{name:14s} {row['pc_success']:5.1f}%  {row['avg_max_reward']:.3f}  "
              f"<0.5: {len(row['below_half']):3d}  switches {row['dominant_switches']:6.1f}  "
              f"stalls {row['stalls']:.2f}", flush=True)  # fmt: skip
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m gpi.bench.composition", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    ap.add_argument("--demos", choices=sorted(DEMOS), required=True)
    ap.add_argument("--protocol", choices=("tune", "heldout", "dp"), default="tune")
    ap.add_argument("--candidates", default=None, help="comma-separated (default: all)")
    ap.add_argument("--obs", choices=("state", "pixels"), default="state")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", required=True, help="where the rows are written")
    args = ap.parse_args(argv)
    names = args.candidates.split(",") if args.candidates else None
    rows = composition_study(args.demos, args.protocol, names, args.workers, args.obs)
    write_json(args.json, {"demos": args.demos, "protocol": args.protocol, "obs": args.obs,
                           "seeds": list(PUSHT_PROTOCOLS[args.protocol].seeds),
                           "rows": rows})  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
