"""The README's Python quick start runs and prints the outcome its comment says; its result tables are
the committed paper board's."""

import contextlib
import io
import json
import pathlib
import re

from mabench.evaluation import leaderboard

README = pathlib.Path(__file__).resolve().parent.parent / "README.md"


def test_python_quick_start_runs_as_documented():
    text = README.read_text()
    block = re.search(r"```python\n(import mabench\n.*?)```", text, re.S).group(1)
    expected = re.search(r"print\(infos\[\"ego\"\]\[\"outcome\"\]\)\s+# (\w+)", block).group(1)
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(block, "README.md", "exec"), {})
    assert out.getvalue().split() == [expected]


def test_readme_is_short():
    assert len(README.read_bytes()) < 10_000


def _paper_board():
    return json.loads((README.parent / "leaderboards" / "paper.json").read_text())


def test_reproduction_table_is_the_committed_boards():
    # the README's reproduction table is the one the committed paper board gives, to the character
    table = leaderboard.reproduction_summary_markdown(_paper_board())
    assert table in README.read_text()


def test_results_table_is_the_committed_boards():
    text = README.read_text()
    header = next(line for line in text.splitlines() if line.startswith("| success / collision [%] |"))
    labels = [c.strip() for c in header.strip("|").split("|")[1:]]
    rates = {
        (c["agent"], c["scenario"]): tuple(round(100 * c["rates"][m]["rate"], 1) for m in ("success", "collision"))
        for c in _paper_board()["cells"]
    }
    rows = re.findall(
        r"^\| ((?:intersection|merge)-[a-z]+) \| (.+) \|$", text.split(header, 1)[1].split("\n\n")[0], re.M
    )
    assert len(rows) == 7
    for scenario, cells in rows:
        for label, cell in zip(labels, cells.split(" | "), strict=True):
            shown = tuple(float(x) for x in cell.split(" / "))
            assert shown == rates[(label, scenario)], (label, scenario)


def test_reference_gives_each_suites_seeds():
    """docs/reference.md's list of suites and seeds is the suites' definition."""
    from mabench.evaluation.suites import SUITES

    text = (README.parent / "docs" / "reference.md").read_text(encoding="utf-8")
    listed = dict(re.findall(r"`(\w+)`\s+(\d+-\d+)", text.split("Suites and their seeds", 1)[1].split("\n\n", 1)[0]))
    assert listed == {n: f"{s.base_seed}-{s.base_seed + s.episodes - 1}" for n, s in SUITES.items()}
