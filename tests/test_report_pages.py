"""The README's and the documentation's tables are generated (`gpi report` blocks), and
the committed ones match the committed results files."""

import json
import re
from pathlib import Path

import pytest

from gpi.eval.report import (
    SUMMARY_ROWS,
    block_markers,
    fill_blocks,
    summary_table,
)
from gpi.tasks.aloha.report import aloha_section

ROOT = Path(__file__).resolve().parents[1]
PAGES = ["README.md", *(f"docs/{p}.md" for p in ("pusht", "maze", "adroit", "robomimic",
         "aloha", "lerobot", "speed", "ray", "method", "own-robot"))]  # fmt: skip


def _block(text: str, name: str) -> str:
    begin, end = block_markers(name)
    return text.split(begin, 1)[1].split(end, 1)[0].strip()


def test_fill_blocks_replaces_every_block_and_refuses_what_it_cannot_fill(tmp_path):
    page = tmp_path / "p.md"
    b1, e1 = block_markers("one")
    b2, e2 = block_markers("two")
    page.write_text(f"# t\n{b1}\nold\n{e1}\ntext\n{b2}\n{e2}\n")
    assert fill_blocks(page, {"one": "A", "two": "B", "unused": "C"}) == ["one", "two"]
    body = page.read_text()
    assert _block(body, "one") == "A" and _block(body, "two") == "B" and "old" not in body
    assert fill_blocks(page, {"one": "A2", "two": "B"}) and _block(page.read_text(), "one") == "A2"
    with pytest.raises(ValueError, match="no data for the block.*two"):
        fill_blocks(page, {"one": "x"})
    assert _block(page.read_text(), "one") == "A2"  # nothing written
    bare = tmp_path / "bare.md"
    bare.write_text("# nothing generated\n")
    with pytest.raises(ValueError, match="no generated block"):
        fill_blocks(bare, {"one": "x"})


def test_the_readme_is_short_and_its_results_are_the_generated_summary(monkeypatch):
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) <= 250
    monkeypatch.chdir(ROOT)
    assert _block(text, "summary") == summary_table().strip()
    tasks = {t for t, f, _ in SUMMARY_ROWS if (ROOT / f).exists()}
    assert {"PushT, state", "ALOHA insertion, state", "robomimic square (scripted demos)"} <= tasks


def test_every_page_block_is_filled():
    for page in PAGES:
        text = (ROOT / page).read_text()
        names = re.findall(r"<!-- report:([\w-]+) \(generated", text)
        assert names, page
        for name in names:
            assert "run `make report`" not in _block(text, name), (page, name)


def test_aloha_section_reads_stages_and_old_files(tmp_path):
    def result(name, policy, **extra):
        r = {"aloha_task": "insertion", "policy": policy, "n_episodes": 50, "pc_success": 40.0,
             "pc_success_ci95": [28.0, 54.0], "avg_max_reward": 0.5,
             "latency_us": {"p50": 100.0, "p99": 200.0}, **extra}  # fmt: skip
        path = tmp_path / name
        path.write_text(json.dumps(r))
        return str(path)

    stages = {f"pc_success_{s}": 50.0 for s in ("grasped", "contact", "inserted")}
    stages.update(
        {f"pc_success_{s}_ci95": [40.0, 60.0] for s in ("grasped", "contact", "inserted")}
    )
    new = result("new.json", {"obs": "state", "frame": "object", "n_demos": 50,
                              "gpi": {"k": 1, "runtime": {"horizon": 100}}}, **stages)  # fmt: skip
    old = result("old.json", {"obs": "state", "horizon": 10, "n_demos": 50})
    text = aloha_section([new, old])
    assert "| ACT, Table I |" in text
    assert "GPI state, object frame, H = 100" in text and "50 [40, 60]" in text
    assert "GPI state, joints frame, H = 10" in text  # before the frame option: joints


def test_every_committed_results_file_passes_the_report_check():
    """The check `gpi report` makes of each results file holds for every one the
    Makefile reports (the maze's have no reward)."""
    from pathlib import Path

    from gpi.eval.report import check_results_file

    root = Path(__file__).resolve().parents[1] / "results"
    files = [p for p in sorted(root.glob("*.json")) if '"per_episode"' in p.read_text()]
    assert len(files) > 50
    for p in files:
        check_results_file(p)
