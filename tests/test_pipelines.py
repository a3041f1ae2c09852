"""Shell pipelines: --json is JSON Lines and nothing else on stdout, progress only on a terminal's
stderr, $DWL_STORE, shell completion."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from helpers import dwl

from dwl_cli.cli import app

ROOT = Path(__file__).resolve().parents[1]
DWL = [sys.executable, "-m", "dwl_cli"]




@pytest.fixture(scope="module")
def base(unadvised: Path) -> Path:
    """A demonstration (run 1) and one practice run without feedback (run 2): conftest's session store."""
    return unadvised


@pytest.fixture
def copy(base: Path, copy_store) -> Path:
    return copy_store(base)


def only_json_lines(text: str) -> list[dict]:
    """Every line of stdout is one JSON object; there is at least one."""
    lines = text.splitlines()
    assert lines, "nothing on stdout"
    rows = [json.loads(line) for line in lines]
    assert all(isinstance(r, dict) for r in rows), rows
    return rows


def shards(store: Path, out: Path) -> list[Path]:
    files = []
    for i in (0, 1):
        f = out / f"shard-{i}.json"
        assert dwl("evaluate", "--store", store, "--runs", "2", "--shard", f"{i}/2", "--shard-out", f).exit_code == 0
        files.append(f)
    return files


DATA_COMMANDS = {
    "demonstrate": lambda s, t: ["demonstrate", "--store", s, "--runs", "1", "--seed", "4"],
    "demonstrate-import": lambda s, t: ["demonstrate", "--store", s, "--teacher-file", ROOT / "teachers" / "example-pairs.csv", "--source", "P"],
    "info": lambda s, t: ["info", "--store", s],
    "practice": lambda s, t: ["practice", "--store", s, "--runs", "1"],
    "advise": lambda s, t: ["advise", "--store", s, "--run", "2", "--file", ROOT / "teachers" / "example-advice.json"],
    "evaluate": lambda s, t: ["evaluate", "--store", s, "--runs", "2"],
    "evaluate-shard": lambda s, t: ["evaluate", "--store", s, "--runs", "2", "--shard", "0/2"],
    "relearn-weights": lambda s, t: ["relearn-weights", "--store", s, "--runs", "2", "--repeats", "2"],
    "merge": lambda s, t: ["merge", *shards(s, t), "--store", s],
    "plot": lambda s, t: ["plot", "--store", s, "--figure", "run", "--run", "1", "--out", t / "run.png"],
    "export": lambda s, t: ["export", "--store", s, "--format", "robomimic", t / "d.hdf5"],
}


@pytest.mark.parametrize("name", list(DATA_COMMANDS))
@pytest.mark.slow
def test_every_data_command_prints_only_json_lines(name: str, copy: Path, tmp_path: Path):
    r = dwl(*DATA_COMMANDS[name](copy, tmp_path), "--json")
    assert r.exit_code == 0, (r.stdout, r.stderr)
    only_json_lines(r.stdout)
    assert r.stderr == ""  # no progress bar off a terminal, no logs


@pytest.mark.slow
def test_reproduce_prints_only_json_lines(tmp_path: Path):
    r = dwl("reproduce", "--out", tmp_path / "res", "--practice-runs", "1", "--evaluate-runs", "2",
            "--relearn-runs", "1", "--relearn-repeats", "1", "--json", "-q")
    assert r.exit_code == 0, r.stderr
    assert {"claim", "held"} <= set(only_json_lines(r.stdout)[0])


@pytest.mark.slow
def test_evaluate_json_piped_into_a_json_parser(base: Path):
    """`dwl evaluate --json | python -c 'parse every line'` in real processes, as in a shell pipeline."""
    parse = ("import json, sys\n"
             "rows = [json.loads(line) for line in sys.stdin]\n"
             "assert rows and all(isinstance(r, dict) for r in rows)\n"
             "print(json.dumps({'n': len(rows), 'speed': rows[0]['speed_mean']}))")
    env = {**os.environ, "DWL_STORE": str(base)}
    producer = subprocess.Popen([*DWL, "evaluate", "--runs", "2", "--json"], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, env=env, cwd=base.parent)
    consumer = subprocess.run([sys.executable, "-c", parse], stdin=producer.stdout, capture_output=True, text=True)
    producer.stdout.close()
    err = producer.stderr.read().decode()
    assert producer.wait() == 0, err
    assert err == ""  # progress bars only on a terminal
    assert consumer.returncode == 0, consumer.stderr
    out = json.loads(consumer.stdout)
    assert out["n"] == 1 and 0.0 < out["speed"] < 1.0


def test_dwl_store_sets_the_default_store(base: Path, tmp_path: Path):
    env = {"DWL_STORE": str(base)}
    r = dwl("export", "--format", "minari", tmp_path / "ds", "--json", env=env)
    assert r.exit_code == 0, r.stderr
    assert (tmp_path / "ds" / "data" / "metadata.json").is_file()
    r = dwl("evaluate", "--runs", "2", "--json", env=env)
    assert r.exit_code == 0 and only_json_lines(r.stdout)[0]["n"] == 2


def test_quiet_is_accepted_by_every_command_with_progress(copy: Path):
    for args in (("demonstrate", "--runs", "1", "--seed", "9"), ("practice", "--runs", "1"),
                 ("relearn-weights", "--runs", "1", "--repeats", "1")):
        r = dwl(*args, "--store", copy, "--quiet", "--json")
        assert r.exit_code == 0 and r.stderr == "", (args, r.stderr)


def test_every_command_takes_quiet_and_json():
    """Scripts can pass -q and --json to any command (those without a progress bar accept and ignore -q)."""
    import typer.main

    group = typer.main.get_command(app)
    for name, cmd in group.commands.items():
        opts = {o for p in cmd.params for o in getattr(p, "opts", [])}
        assert {"--quiet", "-q"} <= opts, name
        assert "--json" in opts, name
    r = dwl("evaluate", "--store", "missing.h5", "-q")
    assert r.exit_code == 2 and "No such option" not in r.stderr


@pytest.mark.slow
def test_shell_completion():
    r = dwl("--help")
    assert "--install-completion" in r.stdout and "--show-completion" in r.stdout
    r = subprocess.run([*DWL, "--show-completion", "bash"], capture_output=True, text=True,
                       env={**os.environ, "SHELL": "/bin/bash"})
    assert r.returncode == 0 and "_DWL_COMPLETE=complete_bash" in r.stdout, (r.stdout, r.stderr)
    env = {**os.environ, "_DWL_COMPLETE": "complete_bash", "COMP_WORDS": "dwl export --format ", "COMP_CWORD": "3"}
    script = Path(sys.executable).parent / "dwl"
    r = subprocess.run([str(script)], capture_output=True, text=True, env=env)
    assert r.returncode == 0 and r.stdout.split() == ["robomimic", "lerobot", "minari"], (r.stdout, r.stderr)
