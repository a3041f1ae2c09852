"""Shared assertions of the CLI tests (imported as ``from helpers import ...``)."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from dwl_cli.cli import app

_runner = CliRunner()


def dwl(*args, env: dict | None = None):
    """``dwl ARGS...`` through typer's CliRunner (arguments made strings; ``env`` added to the environment)."""
    return _runner.invoke(app, [str(a) for a in args], env=env)


def assert_refused(r, *words: str) -> None:
    """Exit code 2, one `dwl: error:` line on stderr containing ``words``, nothing on stdout, no traceback."""
    assert r.exit_code == 2, (r.exit_code, r.stdout, r.stderr, r.exception)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("dwl: error: "), r.stderr
    assert "Traceback" not in r.stderr and r.stdout == ""
    for w in words:
        assert w in lines[0], (w, lines[0])


def json_lines(text: str) -> list[dict]:
    """Every line of ``text`` parsed as JSON."""
    return [json.loads(line) for line in text.splitlines()]
