import json
import threading
from pathlib import Path

import numpy as np
import pytest

from gpi.cli import main
from gpi.eval.harness import evaluate
from gpi.eval.protocols import resolve_seeds as _resolve_seeds
from gpi.eval.report import README_BEGIN, README_END, write_report
from gpi.eval.stats import bootstrap_mean_ci, wilson_ci
from gpi.tasks.pusht import PushTConfig
from gpi.tasks.pusht.protocols import PUSHT_PROTOCOLS as PROTOCOLS

SCHEMA = {
    "task",
    "protocol",
    "seeds",
    "policy",
    "n_episodes",
    "avg_max_reward",
    "avg_max_reward_ci95",
    "pc_success",
    "pc_success_ci95",
    "per_episode",
    "latency_us",
    "policy_bytes",
    "wall_s",
    "versions",
}


def strip_timing(r):
    r = dict(r)
    r.pop("latency_us")
    r.pop("wall_s")
    return r


@pytest.fixture(scope="module")
def short_eval(tmp_path_factory):
    out = tmp_path_factory.mktemp("eval") / "results.json"
    args = [
        "eval",
        "pusht",
        "--obs",
        "state",
        "--demos",
        "human",
        "--seed",
        "100000",
        "--episodes",
        "3",
        "--max-steps",
        "50",
        "--out",
        str(out),
        "--quiet",
        "--workers",
        "1",
        "--projection",
        "sample",
    ]
    assert main(args) == 0
    return out, args


def test_short_eval_writes_a_valid_results_file(short_eval):
    out, _ = short_eval
    r = json.loads(out.read_text())
    assert SCHEMA <= set(r)
    assert r["task"] == "pusht" and r["protocol"] == "custom" and r["seeds"] == [100000, 100003]
    assert r["n_episodes"] == 3 and len(r["per_episode"]) == 3
    for e in r["per_episode"]:
        # the runtime's count of dominant-demo changes between queries (issue 40)
        assert set(e) == {"seed", "policy_seed", "max_reward", "success", "steps",
                          "dominant_switches"}  # fmt: skip
        assert 0 <= e["max_reward"] <= 1 and 1 <= e["steps"] <= 50
        assert 0 <= e["dominant_switches"] < e["steps"]
    assert 0 <= r["pc_success"] <= 100
    lo, hi = r["avg_max_reward_ci95"]
    assert lo <= r["avg_max_reward"] <= hi
    assert r["latency_us"]["p50"] > 0 and r["latency_us"]["n_demo_states"] == 25650
    assert r["policy"]["config"]["gpi"]["projection"] == "sample"
    assert r["policy_bytes"] >= 25650 * 5 * 4  # the demo states, float32
    assert r["versions"]["gym_pusht"]


def test_same_arguments_give_the_same_file_but_timings(short_eval, tmp_path):
    out, args = short_eval
    again = tmp_path / "again.json"
    args = [a if a != str(out) else str(again) for a in args]
    assert main(args) == 0
    assert strip_timing(json.loads(out.read_text())) == strip_timing(json.loads(again.read_text()))


def test_results_do_not_depend_on_the_number_of_workers_or_envs():
    cfg = (
        PushTConfig()
        .replace(projection="sample")
        .replace(noise_start=0.1, noise_end=0.001, subsample=0.5, suppress_steps=2)
    )
    spec = {"config": cfg.to_dict()}
    seeds = (300000, 300005)
    one = evaluate("pusht", spec, seeds, max_steps=30, workers=1, progress=False)
    two = evaluate("pusht", spec, seeds, max_steps=30, workers=2, progress=False)
    assert one["per_episode"] == two["per_episode"]
    # a vector env of 3 (one batched call per step): five episodes, two of them
    # start in envs that finished, one env idles at the end; the same episodes
    vec = evaluate("pusht", spec, seeds, max_steps=30, workers=1, envs=3, progress=False)
    assert vec["per_episode"] == one["per_episode"]
    assert vec["latency_us"]["batch_size"] == 3 and vec["latency_us"]["per_query_p50"] > 0


def test_policy_file_round_trip(tmp_path):
    pf = tmp_path / "policy.npz"
    assert main(["fit", "pusht", "--out", str(pf), "--projection", "sample", "--k", "2"]) == 0
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    common = [
        "eval",
        "pusht",
        "--seed",
        "300000",
        "--episodes",
        "2",
        "--max-steps",
        "20",
        "--quiet",
        "--workers",
        "1",
    ]
    assert main(common + ["--policy-file", str(pf), "--out", str(a)]) == 0
    # the fitted file holds the human demos: the same without --policy-file
    assert main(common + ["--demos", "human", "--projection", "sample", "--k", "2", "--out",
                          str(b)]) == 0  # fmt: skip
    ra, rb = json.loads(a.read_text()), json.loads(b.read_text())
    assert ra["per_episode"] == rb["per_episode"]
    assert ra["policy"]["config"] == rb["policy"]["config"]


def test_video_is_written(tmp_path):
    spec = {"config": PushTConfig().replace(projection="sample").to_dict()}
    evaluate(
        "pusht", spec, (300000, 300001), max_steps=5, workers=1, progress=False, video_dir=tmp_path
    )
    # the one loop's name: task prefix, the harness's seed and policy seed, the outcome
    (video,) = tmp_path.glob("pusht_seed300000_policy0_*.mp4")
    assert video.name in (
        "pusht_seed300000_policy0_fail.mp4",
        "pusht_seed300000_policy0_success.mp4",
    )
    import av

    with av.open(str(video)) as c:
        frames = sum(1 for _ in c.decode(video=0))
    assert frames == 6


def resolve_seeds(*args, **kw):
    return _resolve_seeds(PROTOCOLS, *args, **kw)


def test_protocol_seed_rules():
    assert resolve_seeds("dp") == ("dp", (100000, 100050), 1, 300)
    assert resolve_seeds("paper") == ("paper", (500, 511), 3, 300)
    assert resolve_seeds("heldout")[1] == (200000, 200500)
    assert resolve_seeds("tune", seeds="300000:300010")[0] == "custom"
    assert resolve_seeds(None, seed=5, episodes=3)[1] == (5, 8)
    assert resolve_seeds("dp", policy_seeds=4)[2] == 4
    for bad in (dict(seeds="5:5"), dict(seeds="x"), dict(seed=3), dict(seeds="1:2", seed=1)):
        with pytest.raises(ValueError):
            resolve_seeds("dp", **bad)
    assert PROTOCOLS["tune"].seeds == (300000, 300100)


def test_intervals():
    lo, hi = wilson_ci(8, 10)
    assert lo == pytest.approx(0.4902, abs=1e-3) and hi == pytest.approx(0.9433, abs=1e-3)
    assert wilson_ci(0, 5)[0] == pytest.approx(0.0, abs=1e-12)
    assert wilson_ci(5, 5)[1] == pytest.approx(1.0)
    x = np.random.default_rng(0).uniform(size=40)
    ci = bootstrap_mean_ci(x)
    assert ci == bootstrap_mean_ci(x)  # seeded
    assert ci[0] < x.mean() < ci[1]


def test_report_writes_markdown_and_readme_block(short_eval, tmp_path):
    out, _ = short_eval
    readme = tmp_path / "README.md"
    readme.write_text(f"# x\n{README_BEGIN}\nold\n{README_END}\nrest\n")
    md = tmp_path / "results.md"
    table = write_report([out], out=md, readme=readme)
    assert "| pusht (state) | custom | 100000:100003 ×1 | 3 |" in table
    assert table in md.read_text() and table in readme.read_text()
    assert "old" not in readme.read_text() and readme.read_text().endswith("rest\n")


def test_sweep_keeps_the_best_value_per_axis_and_records_every_run(tmp_path):
    from gpi.tasks.pusht.tune import sweep_pusht

    out = tmp_path / "sweep.json"
    axes = [("k", [{"k": 1}, {"k": 2}]), ("lambda2", [{"lambda2": 0.0}, {"lambda2": 1.0}])]
    start = PushTConfig().replace(projection="sample")
    res = sweep_pusht(
        out,
        start=start,
        axes=axes,
        seeds=(300000, 300002),
        workers=1,
        max_steps=15,
        log=lambda *_: None,
    )
    record = json.loads(out.read_text())
    assert len(record["runs"]) == 4 and record["seeds"] == [300000, 300002]
    first = max(record["runs"][:2], key=lambda r: (r["pc_success"], r["avg_max_reward"]))
    assert record["chosen"]["k"] == first["config"]["k"] == res["chosen"]["k"]
    assert "| 0 | k |" in out.with_suffix(".md").read_text()
    with pytest.raises(ValueError, match="never tune on seeds 0..205"):
        sweep_pusht(out, axes=axes, seeds=(0, 10), workers=1)


def test_sweep_resume_reuses_recorded_runs(tmp_path):
    from gpi.tasks.pusht.tune import sweep_pusht

    out = tmp_path / "sweep.json"
    kw = dict(seeds=(300000, 300002), workers=1, max_steps=10, log=lambda *_: None)
    start = PushTConfig().replace(projection="sample")
    sweep_pusht(out, start=start, axes=[("k", [{"k": 1}, {"k": 2}])], **kw)
    ran = []
    sweep_pusht(
        out,
        axes=[("k", [{"k": 1}, {"k": 2}]), ("lambda2", [{"lambda2": 1.0}])],
        resume=True,
        **{**kw, "log": ran.append},
    )
    assert len(ran) == 1  # only the new value was run
    assert len(json.loads(out.read_text())["runs"]) == 3


def test_report_includes_the_latency_benchmark_against_its_targets(short_eval, tmp_path):
    from gpi.eval.report import bench_section

    row = {
        "backend": "brute",
        "n_states": 25650,
        "batch": 1,
        "what": "act",
        "latency_us": {"p50": 40.0, "p99": 60.0},
        "policy_bytes": 10,
        "build_s": 0.1,
        "recall": 1.0,
    }
    bench = tmp_path / "bench.json"
    bench.write_text(json.dumps({"rows": [row], "machine": {"platform": "x", "cpu_count": 2}}))
    text = bench_section(bench)
    assert "| PushT act, batch 1 (p50) | 20 | 40.0 | brute | no (2× over) |" in text
    assert "| 1M states act, batch 1 (p50) | 100 | not measured | | no |" in text
    out, _ = short_eval
    md = tmp_path / "r.md"
    write_report([out], out=md, bench=bench)
    assert "## Latency and memory" in md.read_text()


def test_pixel_observations_go_through_the_segment_encoder():
    spec = {"config": PushTConfig().replace(projection="sample").to_dict(), "obs": "pixels"}
    r = evaluate("pusht", spec, (100000, 100002), max_steps=15, workers=1, envs=2, progress=False)
    assert r["policy"]["obs"] == "pixels" and r["policy"]["encoder"]["kind"] == "segment"
    assert r["n_episodes"] == 2 and all(e["steps"] == 15 for e in r["per_episode"])
    assert r["latency_us"]["p50"] > 0  # the encoder is inside the timed policy step
    with pytest.raises(ValueError, match="obs: expected one of"):
        evaluate("pusht", {**spec, "obs": "rgb"}, (100000, 100001), max_steps=2, progress=False)


# -- the controllers the runners play ------------------------------------------------------------
# The one episode loop (gpi.eval.episodes.run_episodes) and each runner use only what
# gpi.control.Controller declares; the scan reads every attribute taken on a
# controller (names it is bound to: a local, or self.<name>) in the loop and in each
# runner module (issue 26).
DECLARED = {"queried", "reset", "begin", "act", "explain_last", "record_steps", "step_record",
            "episode_info", "timings", "nbytes", "to_dict"}  # fmt: skip
_SCANS = {
    "loop": ("gpi.eval.episodes", ("controller",)),
    "pusht": ("gpi.tasks.pusht.runner", ("ctl", "controller", "_ctl")),
    "robomimic": ("gpi.tasks.robomimic.runner", ("policy",)),
    "aloha": ("gpi.tasks.aloha.runner", ("policy", "controller")),
    "adroit": ("gpi.tasks.adroit.runner", ("policy",)),
    "maze": ("gpi.tasks.maze.runner", ("controller",)),
}


def _declared() -> set[str]:
    from gpi.control import Controller

    members = {n for n in vars(Controller) if not n.startswith("_")}
    return members | set(Controller.__annotations__)


@pytest.mark.parametrize("scope", sorted(_SCANS))
def test_the_loop_and_runners_use_only_declared_controller_members(scope):
    import ast
    import importlib
    import inspect

    module, names = _SCANS[scope]
    tree = ast.parse(inspect.getsource(importlib.import_module(module)))
    used = set()
    for node in ast.walk(tree):
        if not isinstance(node, ast.Attribute):
            continue
        v = node.value
        on_local = isinstance(v, ast.Name) and v.id in names
        on_self = (isinstance(v, ast.Attribute) and v.attr in names
                   and isinstance(v.value, ast.Name) and v.value.id == "self")  # fmt: skip
        if on_local or on_self:
            used.add(node.attr)
    assert _declared() == DECLARED
    assert used <= DECLARED, (scope, used - DECLARED)
    if scope == "loop":  # the scan sees the loop
        assert {"reset", "begin", "act", "queried", "episode_info", "timings", "record_steps",
                "step_record"} <= used  # fmt: skip


def test_no_runner_has_its_own_step_loop():
    """Every runner is an EpisodeRunnerBase whose run_batch is the one loop
    (run_episodes), or hands its jobs to it (super().run_batch), and nothing else."""
    import ast
    import importlib
    import inspect
    import textwrap

    from gpi.eval.episodes import EpisodeRunnerBase
    from gpi.eval.harness import RUNNERS

    for task, where in RUNNERS.items():
        module, name = where.split(":")
        cls = getattr(importlib.import_module(module), name)
        assert issubclass(cls, EpisodeRunnerBase), task
        fn = ast.parse(textwrap.dedent(inspect.getsource(cls.run_batch)))
        loops = [n for n in ast.walk(fn) if isinstance(n, (ast.For, ast.While))]
        calls = {n.func.id if isinstance(n.func, ast.Name) else n.func.attr
                 for n in ast.walk(fn) if isinstance(n, ast.Call)}  # fmt: skip
        assert not loops and ("run_episodes" in calls or "run_batch" in calls), task


def test_every_runner_has_a_typed_run_spec_that_refuses_unknown_fields():
    """Each registered runner declares its run spec (a RunSpec dataclass, not a dict):
    a misspelt field is refused before any work, naming it; a spec round-trips through
    JSON (what workers and Ray receive), lists as tuples."""
    import dataclasses
    import importlib
    import json

    from gpi.eval.episodes import RunSpec
    from gpi.eval.harness import RUNNERS, evaluate

    required = {"pusht": {"config": {}}, "env": {"policy_file": "p.npz"},
                "aloha": {"task": "transfer-cube"}, "robomimic": {"task": "lift"},
                "adroit": {"task": "door"},
                "maze": {"maze": "umaze", "demos": "d.npz"}}  # fmt: skip
    for task, where in RUNNERS.items():
        module, name = where.split(":")
        cls = getattr(importlib.import_module(module), name)
        assert cls.Spec is not RunSpec and issubclass(cls.Spec, RunSpec), task
        assert dataclasses.is_dataclass(cls.Spec), task
        with pytest.raises(ValueError, match=r"unknown field\(s\) \['demo_epsiodes'\]"):
            cls.Spec.of({**required.get(task, {}), "demo_epsiodes": [1]})
        spec = cls.Spec.of(required.get(task, {}))
        assert cls.Spec.of(json.loads(json.dumps(spec.to_dict()))) == spec, task
    with pytest.raises(ValueError, match=r"unknown field\(s\) \['confg'\] for PushTRun"):
        evaluate("pusht", {"confg": {}}, (0, 1), progress=False)
    from gpi.tasks.pusht.runner import PushTRun

    run = PushTRun.of({"config": {}, "demo_episodes": [0, 2], "record": ["states"]})
    assert run.demo_episodes == (0, 2) and run.to_dict()["record"] == ["states"]
    for bad, match in (({"reset": "gym"}, r"reset: expected one of \('dp', 'env'\), got"),
                       ({"envs": 0}, r"envs: expected >= 1 environments, got 0"),
                       ({}, r"a config \(PushTConfig fields\) or a policy_file")):  # fmt: skip
        with pytest.raises(ValueError, match=match):
            PushTRun.of({"config": {}, **bad} if bad else bad)


# loops that step an env with a policy's or expert's actions outside the one episode
# loop, each with why it is not an evaluation
_STEP_LOOPS_ALLOWED = {
    "gpi/eval/episodes.py": "the one episode loop",
    "gpi/tasks/adroit/generate.py": "demonstrations from the DAPG expert (data, not results)",
    "gpi/tasks/maze/generate.py": "D4RL's waypoint demonstrator (data, not results)",
    "gpi/tasks/robomimic/generate.py": "demonstrations from the scripted expert (data)",
    "gpi/bench/aloha_segment.py": "the encoder bench on scripted rollouts (no policy scored)",
}


def test_no_module_steps_an_env_in_its_own_episode_loop():
    """Every module of gpi: a loop that both acts and steps an env is the one episode
    loop, or data generation / a bench listed above with its reason (before, robomimic's
    failure analysis replayed episodes in its own loop, seeding the policy its own way)."""
    import ast

    root = Path(__file__).resolve().parents[1] / "src"
    found = set()
    for f in sorted((root / "gpi").rglob("*.py")):
        for node in ast.walk(ast.parse(f.read_text())):
            if not isinstance(node, (ast.For, ast.While)):
                continue
            attrs = {n.func.attr for n in ast.walk(node)
                     if isinstance(n, ast.Call) and isinstance(n.func, ast.Attribute)}  # fmt: skip
            if "step" in attrs and attrs & {"act", "act_batch", "select_action"}:
                found.add(f.relative_to(root).as_posix())
    assert found <= set(_STEP_LOOPS_ALLOWED), sorted(found - set(_STEP_LOOPS_ALLOWED))
    assert "gpi/eval/episodes.py" in found  # the scan sees the loop


def _pusht_demos(rng):
    states = [np.c_[rng.uniform(100, 400, (30, 4)), rng.uniform(0, 6, (30, 1))]
              for _ in range(3)]  # fmt: skip
    return states, [s[:, :2] + rng.normal(0, 5, (30, 2)) for s in states]


def _unit(q):
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def _tiny_dp(obs_dim, action_dim):
    pytest.importorskip("torch")
    pytest.importorskip("diffusers")
    from gpi.baselines.diffusion import DiffusionPolicy, DPConfig

    return DiffusionPolicy.untrained(DPConfig(obs_dim=obs_dim, action_dim=action_dim))


def _build_pusht(name, rng, monkeypatch):
    from gpi.tasks.pusht import PushTController, build_pusht_policy
    from gpi.tasks.pusht.baselines import DPController, KNNController, build_knn_policy

    cfg, (S, T) = PushTConfig(), _pusht_demos(rng)
    if name == "PushTController":
        return PushTController(build_pusht_policy(cfg, S, T), cfg, n_envs=3)
    if name == "KNNController":
        return KNNController(build_knn_policy(cfg, S, T), cfg, n_envs=3)
    return DPController(_tiny_dp(6, 2), n_envs=3)


def _lift_states(rng, T):
    # robomimic lift: eef pos, unit eef quat, fingers, cube pos, unit cube quat, cube - eef
    x = np.zeros((T, 19))
    x[:, :3] = np.cumsum(rng.normal(0, 0.01, (T, 3)), 0)
    x[:, 3:7] = _unit(rng.normal(0, 1, 4) + np.cumsum(rng.normal(0, 0.01, (T, 4)), 0))
    x[:, 7:9] = rng.uniform(0, 0.04, (T, 2))
    x[:, 9:12] = rng.normal(0, 0.1, 3)
    x[:, 12:16] = _unit(rng.normal(0, 1, 4))
    x[:, 16:19] = x[:, 9:12] - x[:, :3]
    return x


def _aloha_states(rng, T):
    # transfer-cube: 14 joints, the cube's position and unit quaternion
    x = np.zeros((T, 21))
    x[:, :14] = np.cumsum(rng.normal(0, 0.01, (T, 14)), 0)
    x[:, 14:17] = rng.normal(0, 0.1, 3)
    x[:, 17:21] = _unit(rng.normal(0, 1, 4))
    return x


def _build_single(name, rng, monkeypatch):
    """(controller, one observation, the action size) for the one-env runners."""
    from gpi.data.registry import DemoSet

    if name == "MazeController":  # plans at begin(obs [x, y, vx, vy, goal])
        from gpi.tasks.maze import SuffixPlanner, maze_demos
        from gpi.tasks.maze.policy import MazeController

        legs = [np.c_[np.linspace(0, 1, 10), np.linspace(0, 2, 10), np.zeros((10, 2))]]
        demos = maze_demos("umaze", legs, [np.zeros((10, 2))], np.array([[1.0, 2.0]]))
        ctl = MazeController(SuffixPlanner().fit(demos))
        return ctl, np.r_[0.1, 0.2, 0.0, 0.0, 1.0, 2.0], 2
    if name in ("SuffixFollower", "ReplayController"):
        from gpi.tasks.maze import ReplayController, SuffixFollower

        if name == "SuffixFollower":
            plan = np.c_[np.linspace(0, 1, 10), np.linspace(0, 2, 10)]
            return SuffixFollower().start(plan), np.r_[0.1, 0.2, 0.0, 0.0], 2
        return ReplayController().start(rng.normal(0, 1, (5, 2))), np.zeros(4), 2
    if name in ("AdroitGPI", "ExpertController"):
        import gpi.tasks.adroit as adroit

        task = "door"
        expert = adroit.ExpertPolicy.load(task)
        n, m = expert.obs_dim, len(adroit.ADROIT_JOINTS[task])
        if name == "ExpertController":
            return adroit.ExpertController(task), rng.normal(0, 1, n), m
        # the actuators' ranges without building the env
        monkeypatch.setitem(adroit._RANGES, task, (np.zeros(m), np.ones(m)))
        demos = adroit.adroit_demos(task, [rng.normal(0, 1, (20, n)) for _ in range(3)],
                                    [rng.uniform(-1, 1, (20, m)) for _ in range(3)],
                                    [np.zeros(20)] * 3, np.ones(3, bool), {})  # fmt: skip
        policy = adroit.AdroitGPI(task, adroit.AdroitConfig().replace(k=2, backend="numpy")).fit(
            demos
        )
        return policy, rng.normal(0, 1, n), m
    if name in ("ArmGPI", "ArmKNN"):
        pytest.importorskip("robosuite")
        from gpi.tasks.robomimic.policy import ArmConfig, ArmGPI, ArmKNN

        demos = DemoSet(observations=[_lift_states(rng, 20) for _ in range(3)],
                        actions=[rng.uniform(-1, 1, (20, 7)) for _ in range(3)],
                        format="test", path="-")  # fmt: skip
        cls = ArmGPI if name == "ArmGPI" else ArmKNN
        return (
            cls("lift", ArmConfig().replace(backend="numpy")).fit(demos),
            _lift_states(rng, 1)[0],
            7,
        )
    if name == "robomimic _ExpertController":
        pytest.importorskip("robosuite")
        from gpi.tasks.robomimic.runner import RobomimicEpisodeEnv, _ExpertController

        env = RobomimicEpisodeEnv("lift", "expert", render=False)
        env.reset(0, 11_000_000)
        return _ExpertController("lift", env), env.observations(), 7
    if name == "robomimic _DPController":
        pytest.importorskip("robosuite")
        from gpi.baselines.diffusion import DiffusionPolicy
        from gpi.tasks.robomimic.runner import _DPController

        dp = _tiny_dp(19, 7)
        monkeypatch.setattr(DiffusionPolicy, "load", lambda *a, **k: dp)
        return _DPController("untrained"), _lift_states(rng, 1)[0], 7
    from gpi.tasks.aloha.policy import AlohaConfig, AlohaGPI

    demos = DemoSet(observations=[_aloha_states(rng, 20) for _ in range(3)],
                    actions=[_aloha_states(rng, 20)[:, :14] for _ in range(3)],
                    format="test", path="-")  # fmt: skip
    policy = AlohaGPI("transfer-cube", AlohaConfig().replace(horizon=2)).fit(demos)
    return policy, _aloha_states(rng, 1)[0], 14


# every controller class a runner plays, by runner
CONTROLLERS = {
    "pusht": ("PushTController", "KNNController", "DPController"),
    "maze": ("MazeController", "SuffixFollower", "ReplayController"),
    "adroit": ("AdroitGPI", "ExpertController"),
    "robomimic": ("ArmGPI", "ArmKNN", "robomimic _ExpertController", "robomimic _DPController"),
    "aloha": ("AlohaGPI",),
}


@pytest.mark.parametrize(
    "runner, name", [(r, n) for r, names in CONTROLLERS.items() for n in names]
)
def test_every_controller_the_runners_play_resets_and_acts(runner, name, monkeypatch):
    """reset(seeds) then act(observations) answers with the runner's action shape, and
    the controller is a `Controller`: every member the loop and the runners use."""
    from gpi.control import Controller

    rng = np.random.default_rng(0)
    if runner == "pusht":  # the one batched runner: B envs, reset one at a time
        ctl = _build_pusht(name, rng, monkeypatch)
        obs = np.c_[rng.uniform(100, 400, (3, 4)), rng.uniform(0, 6, (3, 1))]
        for i in range(3):
            ctl.reset(seed=[100 + i], env_ids=[i])
        a = ctl.act(obs)
        assert a.shape == (3, 2) and np.all(np.isfinite(a)), name
        assert ctl.queried.shape == (3,) and ctl.queried.dtype == bool and ctl.queried.all()
        last = ctl.explain_last(1)
        assert (last is not None) == (name == "PushTController"), name
        assert last is None or np.shape(last["world_point"]) == (2,), name
    else:  # one env: one seed, one observation (n,) → one action (m,)
        ctl, x, m = _build_single(name, rng, monkeypatch)
        ctl.reset(seed=[7], env_ids=[0])
        ctl.begin(0, x)
        a = np.asarray(ctl.act(x))
        assert a.shape == (m,) and np.all(np.isfinite(a)), name
        assert np.asarray(ctl.queried).shape == (1,), name
    assert isinstance(ctl, Controller), name
    assert isinstance(ctl.nbytes, int) and ctl.nbytes >= 0, name
    d = ctl.to_dict()
    assert isinstance(d.get("name"), str) and json.loads(json.dumps(d)) == d, name
    assert isinstance(ctl.episode_info(0), dict) and isinstance(ctl.timings(), dict), name


def test_an_interrupted_pool_ends_its_thread_before_it_returns():
    """Before: the pool's thread was left to close its wake-up pipe while Python exited;
    CPython's exit hook wrote to it in the race (EBADF: a traceback under `gpi eval`'s
    one-line SIGTERM report, CI stop 47)."""
    from concurrent.futures.process import _ExecutorManagerThread

    from gpi.eval.harness import _process_pool

    spec = {"config": PushTConfig().replace(projection="sample").to_dict()}
    jobs = [(300000 + i, 0, None) for i in range(8)]
    chunks = [(jobs[i : i + 2], 30) for i in range(0, len(jobs), 2)]

    class Interrupting:
        def update(self, n):
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        _process_pool("pusht", spec, chunks, 2, Interrupting(), None)
    left = [t for t in threading.enumerate() if isinstance(t, _ExecutorManagerThread)]
    assert not any(t.is_alive() for t in left)
