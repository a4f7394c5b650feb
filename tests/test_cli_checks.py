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
