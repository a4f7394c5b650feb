"""CLI input checks (issue 14, defects 11, 12, 14): errors before any episode runs."""

import importlib.util
import json

import pytest

from gpi.cli import main


@pytest.mark.parametrize(
    "argv",
    [
        ["eval", "pusht", "--max-steps", "0"],
        ["eval", "pusht", "--max-steps", "-1"],
        ["eval", "pusht", "--workers", "0"],
        ["eval", "pusht", "--workers", "-2"],
        ["eval", "pusht", "--envs", "0"],
        ["eval", "pusht", "--seed", "3", "--episodes", "0"],
    ],
)
def test_counts_below_one_are_refused_by_the_parser(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    assert "expected an integer >= 1" in capsys.readouterr().err


def test_an_encoder_without_pixels_is_refused(capsys):
    assert main(["eval", "pusht", "--obs", "state", "--encoder", "pose"]) == 2
    assert "--encoder: only with --obs pixels" in capsys.readouterr().err


def test_negative_seeds_get_the_seed_parsers_message(capsys):
    assert main(["eval", "pusht", "--seeds", "-5:-3"]) == 2
    assert "seeds are integers >= 0" in capsys.readouterr().err


def test_report_names_a_file_that_is_not_a_results_file(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"hello": 1}))
    assert main(["report", str(bad)]) == 2
    assert "bad.json: not a gpi results file" in capsys.readouterr().err
    broken = tmp_path / "broken.json"
    broken.write_text("{")
    assert main(["report", str(broken)]) == 2
    assert "broken.json: not a readable JSON file" in capsys.readouterr().err


def test_an_unwritable_out_is_found_before_the_evaluation(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main(["eval", "pusht", "--seeds", "0:1", "--out", str(blocker / "r.json")]) == 2
    err = capsys.readouterr().err
    assert "is a file, not a folder" in err


def test_a_missing_extra_is_named_before_any_worker_starts(monkeypatch, capsys):
    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util,
        "find_spec",
        lambda name, *a: None if name == "gym_pusht" else real(name, *a),
    )
    assert main(["eval", "pusht", "--seeds", "0:1"]) == 2
    assert "pip install 'gpi-imitation[pusht]'" in capsys.readouterr().err


# -- issue 41: every option either acts or is refused, in one line naming it ---------------
needs_pusht = pytest.mark.skipif(
    importlib.util.find_spec("gym_pusht") is None, reason="needs gym-pusht"
)


@needs_pusht
@pytest.mark.parametrize(
    "argv,match",
    [
        (["eval", "pusht", "--sampler", "ddpm100"], "--sampler: only with --policy dp"),
        (["eval", "pusht", "--w-latent", "0.5"], "--w-latent: only with"),
        (["eval", "pusht", "--checkpoint", "."], "--checkpoint: with --policy dp"),
        (["eval", "pusht", "--viz-episodes", "2"], "--viz-episodes: only with --viz"),
        (["eval", "pusht", "--subsample-mode", "states-per-episode"], "subsample_mode"),
        (["viz", "pusht", "--seed", "1", "--out", "x.rrd", "--video", "v"], "--video"),
        (["viz", "pusht", "--seed", "1", "--out", "x.rrd", "--episodes", "3"], "--episodes"),
        (["viz", "pusht", "--seed", "1", "--out", "x.rrd", "--policy-seeds", "2"],
         "--policy-seeds"),
        (["viz", "pusht", "--seed", "1", "--out", "x.rrd", "--envs", "4"], "--envs"),
        (["eval", "pusht", "--mode-agreement", "0.9"], "acts only with --composition mode"),
        (["eval", "pusht", "--policy", "knn", "--lambda1", "7"],
         "--lambda1: --policy knn does not read it"),
        (["eval", "pusht", "--stall-ratio", "0.5"], "acts only with --stall-steps > 0"),
        (["eval", "pusht", "--horizon-mode", "authors"], "acts only with --horizon > 1"),
        (["data", "generate", "pusht", "--seeds", "10000000:10000001", "--out", "o.zarr",
          "--sampler", "ddpm100"], "--sampler, --checkpoint: only with --policy dp"),
    ],
)  # fmt: skip
def test_options_that_would_not_act_are_refused(argv, match, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and match in err[0], err


def test_a_protocol_given_other_seeds_says_it_becomes_custom(capsys):
    from gpi.eval.protocols import resolve_seeds
    from gpi.tasks.pusht.protocols import PUSHT_PROTOCOLS

    name = resolve_seeds(PUSHT_PROTOCOLS, "heldout", "200000:200010")[0]
    assert name == "custom" and "recorded as protocol 'custom'" in capsys.readouterr().err
    resolve_seeds(PUSHT_PROTOCOLS, None, "200000:200010")  # no protocol named: nothing said
    assert capsys.readouterr().err == ""


def test_negative_actuated_indices_are_refused(capsys, tmp_path):
    f = tmp_path / "d.npz"
    f.write_bytes(b"x")
    assert main(["fit", "--data", str(f), "--actuated", "-1", "-2",
                 "--out", str(tmp_path / "p.npz")]) == 2  # fmt: skip
    assert "--actuated: -1 is negative" in capsys.readouterr().err


def test_a_runtime_reset_names_each_env_once():
    import numpy as np

    from gpi import GPIPolicy, GPIRuntime

    rt = GPIRuntime(GPIPolicy().fit([np.c_[np.arange(5.0), np.zeros(5)]]), n_envs=2)
    with pytest.raises(ValueError, match="each env once"):
        rt.reset(seed=[1, 2], env_ids=[0, 0])


def test_a_metric_without_a_robot_term_is_refused():
    from gpi import Euclidean, StateMetric, Term

    with pytest.raises(ValueError, match="no robot term"):
        StateMetric([Term("a", (0, 1), Euclidean(), role="env")], 2)


@needs_pusht
def test_a_policy_file_records_the_data_it_was_fitted_on(tmp_path):
    import shutil
    from pathlib import Path

    from gpi.tasks.pusht.runner import PushTEpisodeRunner

    zarr = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "pusht"
    zarr = zarr / "pusht_cchi_v7_replay.zarr"
    if not zarr.exists():
        pytest.skip("needs ../shared/data/pusht")
    local = tmp_path / "mine.zarr"
    shutil.copytree(zarr, local, ignore=shutil.ignore_patterns("img"))
    out = tmp_path / "p.npz"
    assert main(["fit", "pusht", "--data", str(local), "--out", str(out)]) == 0
    runner = PushTEpisodeRunner({"policy_file": str(out)})
    assert runner.describe()["policy"]["data"] == str(local.resolve())  # before: "embedded"
