import json
import subprocess
import sys

from gpi.cli import build_parser, main


def test_help_lists_every_subcommand_with_a_description(capsys):
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    assert set(sub.choices) >= {"example2d", "version"}
    assert main([]) == 2  # no command: print the help
    text = " ".join(capsys.readouterr().out.split())
    for action in sub._choices_actions:
        assert action.help, f"{action.dest} has no one-line description"
        assert action.dest in text and " ".join(action.help.split()) in text


def test_gpi_command_is_installed():
    out = subprocess.run(
        [sys.executable, "-m", "gpi.cli", "--help"], capture_output=True, text=True, check=True
    ).stdout
    assert "example2d" in out and "version" in out


def test_example2d_writes_the_four_figures_and_metrics(tmp_path, capsys):
    assert main(["example2d", "--out", str(tmp_path), "--steps", "80"]) == 0
    assert capsys.readouterr().out.strip().splitlines()[-1] == str(tmp_path)
    pngs = sorted(p.name for p in tmp_path.glob("*.png"))
    assert pngs == [
        "a_demonstrations.png",
        "b_energy_landscape.png",
        "c_flow_progression.png",
        "d_flow_progression_attraction.png",
    ]
    for name in pngs:
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    m = json.loads((tmp_path / "metrics.json").read_text())
    with_attraction = m["rollouts"]["progression+attraction"]
    assert all(
        r["branch"] in ("left", "right") and r["final_distance"] < 1e-6 for r in with_attraction
    )
    assert all(r["branch"] == "gap" for r in m["rollouts"]["progression"])


def test_cli_reports_bad_arguments(tmp_path, capsys):
    assert main(["example2d", "--out", str(tmp_path), "--beta", "-1"]) == 2
    assert "beta: expected a finite number > 0" in capsys.readouterr().err


def test_core_imports_neither_torch_nor_gym():
    code = (
        "import sys, gpi, gpi.policy, gpi.runtime, gpi.metrics, gpi.cli;"
        "bad = [m for m in sys.modules if m.split('.')[0] in "
        "('torch', 'gym', 'gymnasium', 'gym_pusht', 'matplotlib', 'diffusers')];"
        "print(bad); sys.exit(1 if bad else 0)"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
