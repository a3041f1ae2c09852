"""docs/api.md's examples, run as written: every ``>>>`` block, in order, as one doctest in an empty directory."""

from __future__ import annotations

import doctest
import re
from pathlib import Path

import pytest

API = Path(__file__).resolve().parents[1] / "docs" / "api.md"
COMMANDS = ["demonstrate", "info", "practice", "advise", "evaluate", "relearn-weights", "weigh", "merge", "plot",
            "export", "check", "reproduce"]


def _examples() -> str:
    """The ``python`` blocks of docs/api.md that hold ``>>>`` lines, joined in order."""
    blocks = re.findall(r"```python\n(.*?)```", API.read_text(), re.S)
    return "\n".join(b for b in blocks if ">>> " in b)


def test_every_command_has_an_example():
    text = API.read_text()
    for name in COMMANDS:
        assert f"### `dwl {name}`" in text, name


@pytest.mark.slow
def test_the_examples_run_as_a_doctest_from_an_empty_directory(tmp_path: Path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for var in ("DWL_STORE", "SLURM_ARRAY_TASK_ID", "SLURM_ARRAY_TASK_COUNT"):
        monkeypatch.delenv(var, raising=False)
    test = doctest.DocTestParser().get_doctest(_examples(), {}, "docs/api.md", str(API), 0)
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS)
    runner.run(test)
    assert runner.summarize(verbose=False).failed == 0
    assert (tmp_path / "store" / "log").is_dir() and (tmp_path / "section-v" / "report.md").is_file()
