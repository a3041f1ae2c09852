"""The README's BC example with imitation (which needs gymnasium 0.29), run as written from an empty directory."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from helpers import dwl

pytest.importorskip("imitation")

README = Path(__file__).resolve().parents[1] / "README.md"


@pytest.mark.slow
def test_bc_from_a_robomimic_export_drives_the_env_as_the_readme_says(tmp_path: Path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("DWL_STORE", raising=False)
    text = README.read_text()
    rest = text[text.index("**BC with imitation.**"):]
    prose, block = rest.split("\n\n")[0], re.search(r"```python\n(.*?)```", rest, re.S).group(1)
    commands = re.findall(r"`dwl ([^`]+)`", prose)
    assert [c.split()[0] for c in commands] == ["demonstrate", "export"]
    for c in commands:
        r = dwl(*c.split())
        assert r.exit_code == 0, (c, r.stderr)
    namespace: dict = {}
    exec(compile(block, str(README), "exec"), namespace)
    assert len(namespace["demos"]) == 4 and sum(len(t) for t in namespace["demos"]) == 585 + 588 + 585 + 587
    mean = float(re.search(r"mean return (\d\.\d+) ±", capsys.readouterr().out).group(1))
    assert 0.7 < mean <= 1.0  # the teacher's runs score 0.766; a policy that leaves the corridor scores far less
