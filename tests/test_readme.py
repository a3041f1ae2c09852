"""The README's examples, run as written: the human-in-the-loop block from an empty directory, and
what the README says of every command's options."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest
from helpers import dwl

from dwl_cli import store
from dwl_cli.cli import app

README = Path(__file__).resolve().parents[1] / "README.md"


def _block(heading: str) -> str:
    """The first ```bash block after ``heading`` in the README."""
    text = README.read_text()
    rest = text[text.index(heading):]
    return re.search(r"```bash\n(.*?)```", rest, re.S).group(1)


def _run(block: str, cwd: Path) -> list[str]:
    """Each `dwl ...` line of a shell block run through the CLI in ``cwd`` (heredocs written as files);
    the commands run, in order."""
    lines, ran = iter(block.splitlines()), []
    for line in lines:
        if m := re.match(r"cat > (\S+) <<'EOF'$", line):
            body = []
            for inner in lines:
                if inner == "EOF":
                    break
                body.append(inner)
            (cwd / m.group(1)).write_text("\n".join(body) + "\n")
            continue
        words = shlex.split(line, comments=True)
        if not words:
            continue
        assert words[0] == "dwl", f"the block has a line this test cannot run: {line!r}"
        r = dwl(*words[1:])
        assert r.exit_code == 0, (line, r.stderr, r.exception)
        ran.append(" ".join(words))
    return ran


@pytest.mark.slow
def test_the_human_in_the_loop_block_works_as_written_from_an_empty_directory(tmp_path: Path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("DWL_STORE", raising=False)
    ran = _run(_block("### The human in the loop"), tmp_path)
    assert any(c.startswith("dwl advise --run 2 --file") for c in ran)
    path = tmp_path / "dwl-store"  # the default --store
    s = store.read_summary(path)
    assert [r.kind for r in s.runs] == ["demonstration", "practice", "practice"]
    points = {src.name: src.n_points for src in s.sources}
    assert list(points) == ["T", "C", "A"] and points["A"] > 0
    origins = {n: run for n, (run, _) in store.read_point_origins(path).items()}
    assert (origins["C"] == 2).sum() == 120  # the confirmed stretch of run 2: steps 0 to 119 (the end is excluded)
    assert {2, 3} <= set(origins["A"].tolist())  # the advice file's operators on run 2, the scripted advisor's on 3
    assert (tmp_path / "run2.png").read_bytes().startswith(b"\x89PNG")


def _options(name: str) -> set[str]:
    import typer.main

    cmd = typer.main.get_command(app).commands[name]
    return {opt for p in cmd.params for opt in getattr(p, "opts", [])}


@pytest.mark.parametrize("name", ["demonstrate", "practice", "advise", "evaluate", "relearn-weights", "weigh", "merge",
                                  "plot", "info", "export", "check"])
def test_every_command_on_a_store_takes_store(name: str):
    assert "--store" in _options(name)


@pytest.mark.parametrize("name", ["demonstrate", "practice", "evaluate", "relearn-weights", "weigh", "reproduce",
                                  "export"])
def test_every_command_that_draws_random_numbers_takes_seed(name: str):
    assert "--seed" in _options(name)


@pytest.mark.parametrize("name", ["reproduce", "merge", "plot", "export"])
def test_every_command_that_writes_an_out_path_takes_force(name: str):
    assert "--force" in _options(name)


def test_the_python_api_block_runs_as_a_doctest(tmp_path: Path, monkeypatch):
    import doctest

    monkeypatch.chdir(tmp_path)
    text = README.read_text()
    section = text[text.index("## Python API"):]
    section = section[: section.index("\n## ", 1)]
    block = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    test = doctest.DocTestParser().get_doctest(block, {}, "README.md: Python API", str(README), 0)
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS)
    runner.run(test)
    assert runner.summarize(verbose=False).failed == 0
    assert (tmp_path / "api-store").exists()


@pytest.mark.slow
def test_the_your_own_environment_example_works_as_written_from_an_empty_directory(tmp_path: Path):
    """The env in the README's mymod.py, then its shell block run by bash with the installed `dwl` script."""
    import json
    import os
    import subprocess
    import sys

    pytest.importorskip("gymnasium")
    text = README.read_text()
    rest = text[text.index("## Your own environment"):]
    (tmp_path / "mymod.py").write_text(re.search(r"```python\n(.*?)```", rest, re.S).group(1))
    env = {k: v for k, v in os.environ.items() if k not in ("DWL_STORE", "PYTHONPATH")}
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    r = subprocess.run(["bash", "-euc", _block("## Your own environment")], cwd=tmp_path, env=env,
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert re.search(r"expert\s*│\s*1\.000", r.stdout) and re.search(r"shaky\s*│\s*0\.000", r.stdout)
    summary = json.loads((tmp_path / "mine" / "summary.json").read_text())
    assert summary["settings"]["env"] == "mymod:MyEnv-v0"
    assert list(summary["scenarios"]) == ["teachers", "corrupted", "regional", "complement"]
