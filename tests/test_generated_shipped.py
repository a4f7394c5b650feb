"""The generated PushT demos shipped in gpi, and `--demos human+generated | human`."""

import json

import numpy as np
import pytest

from gpi.cli import main
from gpi.data.pusht import (
    GENERATED_EPISODES,
    GENERATED_SEEDS,
    load_pusht_generated,
    load_pusht_lowdim,
)
from gpi.tasks.pusht import PUSHT_PRESETS


def test_the_shipped_set_is_gpis_own_output_on_reserved_seeds():
    from importlib import resources

    from gpi.data import load_demos

    states, actions = load_pusht_generated()
    assert len(states) == GENERATED_EPISODES and sum(map(len, states)) == 65_186
    assert GENERATED_SEEDS[0] >= 10_000_000  # protocols.md: never an evaluation seed
    for s, a in zip(states, actions):
        assert s.shape[1] == 5 and a.shape == (len(s), 2)
        assert np.all(np.isfinite(s)) and np.all((s[:, :2] >= 0) & (s[:, :2] <= 512))
    with resources.as_file(resources.files("gpi.data") / "pusht_generated.npz") as f:
        info = load_demos(f).info
    assert info["gpi"]["generator"] == "gpi data generate pusht"
    assert "10000000:10001000" in info["source"]
    # round 1 (the tuned preset on the human demos), its circling near the goal cut
    assert info["gpi"]["preset"] == "tuned" and info["gpi"]["near_goal_steps"] == 60
    assert len(info["gpi"]["episode_seeds_cut"]) == 338
    size = (resources.files("gpi.data") / "pusht_generated.npz").stat().st_size
    assert size < 5e6  # a few MB


def test_a_damaged_shipped_set_is_refused(monkeypatch):
    import gpi.data.pusht as pusht

    real = pusht.load_pusht_lowdim

    def damaged(path=None):
        s, a = real(path)
        s[0] = s[0] + 1.0
        return s, a

    monkeypatch.setattr(pusht, "load_pusht_lowdim", damaged)
    with pytest.raises(ValueError, match="not the set gpi shipped"):
        pusht.load_pusht_generated()


def test_the_generated_preset_is_tuned_with_progression_stopped_at_a_demos_end():
    """The tuned preset with two fields the tune seeds chose for the human + generated
    demos: progression stopped at a demo's end, and a demo's still stretches held at
    their last command (`stationary_tol` 0.5 demo steps)."""
    tuned, gen = PUSHT_PRESETS["tuned"], PUSHT_PRESETS["generated"]
    assert tuned.stop_at_end is False and gen.stop_at_end is True
    assert tuned.gpi.stationary_tol == 0.0 and gen.gpi.stationary_tol == 0.5
    assert gen.replace(stop_at_end=False, stationary_tol=0.0) == tuned


def _eval(tmp_path, name, *args):
    out = tmp_path / f"{name}.json"
    assert main(["eval", "pusht", "--seeds", "400000:400002", "--workers", "1", "--quiet",
                 "--out", str(out), *args]) == 0  # fmt: skip
    return json.loads(out.read_text())


def test_eval_uses_human_and_generated_demos_by_default_and_says_so(tmp_path):
    from gpi.eval.report import results_table

    default = _eval(tmp_path, "default")
    human = _eval(tmp_path, "human", "--demos", "human")
    n_human = sum(map(len, load_pusht_lowdim()[0]))
    assert default["policy"]["demos"] == "human+generated"
    assert default["policy"]["preset"] == "generated"
    assert default["latency_us"]["n_demo_states"] == n_human + 65_186
    assert default["policy"]["n_extra_demos"] == GENERATED_EPISODES
    assert human["policy"]["demos"] == "human" and human["policy"]["preset"] == "human"
    assert human["latency_us"]["n_demo_states"] == n_human
    table = results_table([tmp_path / "default.json", tmp_path / "human.json"])
    assert "demos: human+generated (675 generated)" in table and "demos: human |" in table
    # a preset given is the policy it names, on the human demos it was chosen for
    paper = _eval(tmp_path, "paper", "--preset", "paper")["policy"]
    assert paper["preset"] == "paper" and paper["demos"] == "human"


def test_demos_option_is_checked(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["eval", "pusht", "--demos", "all", "--out", str(tmp_path / "x.json")])
    assert "--demos: invalid choice" in capsys.readouterr().err
    from gpi.tasks.pusht.runner import PushTEpisodeRunner

    with pytest.raises(ValueError, match="human\\+generated"):  # dp has its own demos
        PushTEpisodeRunner({"config": PUSHT_PRESETS["tuned"].to_dict(), "policy": "dp",
                            "checkpoint": str(tmp_path), "demos": "human+generated"})  # fmt: skip


def test_at_a_demos_end_the_generated_preset_holds_where_tuned_pushes_on():
    # the cause of 86 of the 90 failed heldout episodes before the generated preset: at
    # a demo's last state (every demo ends at success, mid-push) tuned replays the last
    # push, which carries the block past the goal
    from gpi.tasks.pusht import PushTAdapter
    from gpi.tasks.pusht.config import build_pusht_policy

    states, actions = load_pusht_lowdim()
    states, actions = states[:20], actions[:20]
    last = states[3][-1]
    pushes = {}
    for name in ("tuned", "generated"):
        cfg = PUSHT_PRESETS[name].replace(k=1)
        x = PushTAdapter(cfg.frame).features(last)
        e = build_pusht_policy(cfg, states, actions).explain(x)
        j = int(e["demo"][0])  # demo 3 or one that ends at the same state
        assert e["distance"][0] < 1e-6 and e["index"][0] == len(states[j]) - 1
        pushes[name] = float(np.linalg.norm(e["progression"][0]))
    assert pushes["tuned"] > 1.0 and pushes["generated"] == 0.0


def test_the_robomimic_section_reads_results_whose_gpi_parameters_are_nested():
    # results written since GPI's parameters nest under "gpi" (robomimic Square's)
    # broke `gpi report` with a KeyError on 'k'
    from pathlib import Path

    from gpi.tasks.robomimic.report import robomimic_section

    text = robomimic_section([Path("results/robomimic_square_gpi.json")])
    assert "gpi (K=" in text and "square" in text


def test_failures_are_sorted_by_cause_from_a_rerun_that_agrees(tmp_path):
    from gpi.tasks.pusht.failures import failure_cause, pusht_failure_causes

    assert failure_cause(0.2, 50.0).startswith("block never near the goal")
    assert failure_cause(0.99, 2000.0) == "near the goal, then the pusher circles the block"
    assert failure_cause(0.99, 100.0) == "near the goal, then the pusher holds still"
    assert failure_cause(0.8, 2000.0) == "block pushed, not near the goal"
    out = tmp_path / "r.json"
    args = ["eval", "pusht", "--demos", "human", "--seeds", "400000:400002", "--max-steps",
            "30", "--workers", "1", "--quiet", "--out", str(out)]  # fmt: skip
    assert main(args) == 0
    results = json.loads(out.read_text())
    causes = pusht_failure_causes(results)
    assert causes["n_failures"] == sum(not e["success"] for e in results["per_episode"]) > 0
    assert causes["reruns_agree"] and sum(causes["counts"].values()) == causes["n_failures"]
    with pytest.raises(ValueError, match="not a PushT results file"):
        pusht_failure_causes({"task": "maze", "policy": {}})


def test_failures_of_the_lerobot_protocol_rerun_with_its_own_reset(tmp_path):
    """A results file of `--protocol lerobot` (gym-pusht's own reset) records its reset
    rule at its top level; the failure analysis read it from a nested key, reran the
    episodes under Diffusion Policy's reset, and sorted other episodes (reruns
    disagreed)."""
    from gpi.tasks.pusht.failures import pusht_failure_causes

    out = tmp_path / "r.json"
    args = ["eval", "pusht", "--demos", "human", "--protocol", "lerobot", "--seeds",
            "1000:1002", "--max-steps", "20", "--workers", "1", "--quiet",
            "--out", str(out)]  # fmt: skip
    assert main(args) == 0
    results = json.loads(out.read_text())
    assert results["reset_rule"].startswith("gym-pusht's own")
    causes = pusht_failure_causes(results)
    assert causes["n_failures"] == 2 and causes["reruns_agree"]


def test_videos_draw_the_demo_that_weighed_most_around_kappa():
    from gpi.tasks.pusht import PushTAdapter
    from gpi.tasks.pusht.config import build_pusht_policy
    from gpi.tasks.pusht.controller import PushTController

    states, actions = load_pusht_lowdim()
    cfg = PUSHT_PRESETS["tuned"]
    ctl = PushTController(build_pusht_policy(cfg, states[:30], actions[:30]), cfg)
    obs = states[4][20] + np.array([6.0, -4.0, 0.0, 0.0, 0.0])
    ctl.act(obs)
    path = ctl.demo_path(0, before=5, after=5)
    last = ctl.explain_last(0)
    top = int(np.argmax(last["weight"]))
    assert path["demo"] == last["demo"][top] and path["weight"] == last["weight"][top]
    demo = states[path["demo"]]
    k = int(round(path["index"]))
    rows = demo[max(0, k - 5) : k + 6]
    # the demo's agent positions, carried from their block pose to the current one
    expected = PushTAdapter(cfg.frame).position_to_world(
        obs, PushTAdapter(cfg.frame).features(rows)[:, :2]
    )
    assert np.allclose(path["path"], expected, atol=1e-3)
