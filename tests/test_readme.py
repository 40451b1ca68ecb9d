"""The README's Python quick start runs and prints the outcome its comment says."""

import contextlib
import io
import pathlib
import re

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
