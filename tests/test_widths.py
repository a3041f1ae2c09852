"""Output that fits the terminal: the real `dwl` in a pseudo-terminal of 60, 80 and 120 columns.

For info, practice, advise, evaluate, demonstrate (also the table after a keyboard drive) and every --help:
no line is wider than the terminal, no value is cut (no "…" anywhere), and every number and name the
command's --json gives appears whole in the text.  Stores are small (tests/helpers.py SHORT_TRACK, two runs).
"""

from __future__ import annotations

import fcntl
import os
import re
import select
import shutil
import struct
import subprocess
import sys
import termios
import time
from pathlib import Path

import pytest
import typer.main
from helpers import SHORT_TRACK, dwl, json_lines

from dwl_cli import store as dwl_store
from dwl_cli.cli import app
from dwl_cli.cli.common import PLAIN_HELP_BELOW, Names

ROOT = Path(__file__).resolve().parents[1]
WIDTHS = [60, 80, 120]
SLOW = pytest.mark.slow
SOME = [60, pytest.param(80, marks=SLOW), pytest.param(120, marks=SLOW)]
"""The widths of a command's test: 60 always, 80 and 120 with the slow tests."""
ALL_SLOW = [pytest.param(c, marks=SLOW) for c in WIDTHS]
_ESCAPE = re.compile(r"\x1b\[[0-9;?]*[A-Za-z]|\x1b\][^\x07]*\x07|\x1b[()][A-Z0-9]|\x1b[=>78]")


def _env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("DWL_") and k not in ("COLUMNS", "LINES")}
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [env.get("PYTHONPATH")])])
    return {**env, "TERM": "xterm-256color", "DWL_LOCK": "flock"}


def on_pty(args: list, cols: int, keys: list[tuple[str, bytes]] = (), cwd: Path | None = None) -> str:
    """``python -m dwl_cli ARGS`` with stdin, stdout and stderr on a pseudo-terminal of ``cols`` x 24 (and no
    COLUMNS in its environment): what the terminal received, as text.  ``keys``: (text to wait for, bytes to
    type then)."""
    master, slave = os.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, cols, 0, 0))
    proc = subprocess.Popen([sys.executable, "-m", "dwl_cli", *map(str, args)], stdin=slave, stdout=slave,
                            stderr=slave, env=_env(), cwd=cwd, start_new_session=True)
    keys, out, deadline = list(keys), b"", time.monotonic() + 120
    try:
        while time.monotonic() < deadline:
            if keys and keys[0][0].encode() in out:
                os.write(master, keys.pop(0)[1])
            if select.select([master], [], [], 0.05)[0]:
                try:
                    data = os.read(master, 65536)
                except OSError:
                    break
                out += data
            elif proc.poll() is not None:
                break
        assert proc.wait(timeout=10) == 0, out[-2000:]
    finally:
        if proc.poll() is None:
            proc.kill()
        os.close(master)
        os.close(slave)
    return out.decode("utf-8", "replace")


def lines_of(terminal: str) -> list[str]:
    """What a person sees, line by line: escape sequences removed, a line redrawn after a carriage return or an
    erase taken as a line of its own (a progress bar's every state)."""
    return [x for x in re.split(r"\r\n|\n|\r|\x1b\[2K|\x1b\[1A|\x1b\[\?25[lh]", terminal)
            for x in [_ESCAPE.sub("", x)] if x.strip()]


def fits(terminal: str, cols: int) -> str:
    """The terminal's text, checked: no line wider than ``cols``, nothing cut with an ellipsis."""
    lines = lines_of(terminal)
    wide = [x for x in lines if len(x) > cols]
    assert not wide, (cols, wide)
    text = "\n".join(lines)
    assert "…" not in text, text
    return text


def whole(text: str, *values: object) -> None:
    """Every value is a whole word of ``text`` (between spaces, table borders or punctuation)."""
    words = set(re.split(r"[\s│┃|,;()]+", text))
    missing = [v for v in map(str, values) if v not in words]
    assert not missing, (missing, text)


@pytest.fixture(scope="module")
def stores(tmp_path_factory) -> Path:
    """``demonstrated``: 2 demonstrations on the short track; ``practiced``: also 2 practice runs (advised);
    ``unadvised``: also 1 practice run without advice."""
    where = tmp_path_factory.mktemp("widths")
    (where / "short.toml").write_text(SHORT_TRACK)
    base = where / "demonstrated"
    assert dwl("demonstrate", "--store", base, "--track", where / "short.toml", "--runs", 2, "-q").exit_code == 0
    shutil.copytree(base, where / "practiced")
    assert dwl("practice", "--store", where / "practiced", "--runs", 2, "-q").exit_code == 0
    shutil.copytree(base, where / "unadvised")
    assert dwl("practice", "--store", where / "unadvised", "--runs", 1, "--advisor", "none", "-q").exit_code == 0
    return where


@pytest.mark.slow
def test_rich_sees_the_pty_width():
    """Help fills the pty's width: typer's rich panels from PLAIN_HELP_BELOW columns, click's plain help below."""
    for cols in WIDTHS:
        text = on_pty(["--help"], cols)
        if cols >= PLAIN_HELP_BELOW:
            borders = [x for x in lines_of(text) if x.startswith("╭")]
            assert borders and all(len(x) == cols for x in borders), (cols, borders)
        else:
            widths = [len(x) for x in lines_of(text)]
            assert "╭" not in text and cols - 12 <= max(widths) <= cols, (cols, max(widths))


@pytest.mark.parametrize("cols", SOME)
def test_info_shows_every_number_whole(stores, cols):
    text = fits(on_pty(["info", "--store", stores / "practiced"], cols), cols)
    s = json_lines(dwl("info", "--store", stores / "practiced", "--json").stdout)[0]
    for src in s["sources"]:
        whole(text, src["name"], src["kind"], src["points"], f"{src['share']:.2f}", f"{src['log_weight']:.3f}",
              f"{src['weight']:.3f}")
        words = src["description"].split()  # long text wraps, but not one word a row
        assert any(" ".join(words[i:i + 2]) in text for i in range(len(words) - 1)), (words, text)
    whole(text, f"{s['track']['length_m']:.3f}", f"{s['policy']['bandwidth']:.4g}")


def _copy(src: Path, tmp_path: Path, name: str) -> Path:
    shutil.copytree(src, tmp_path / name)
    return tmp_path / name


def _practice_numbers(text: str, rows: list[dict]) -> None:
    for r in rows:
        whole(text, r["run"], r["outcome"], f"{r['distance']:.3f}", f"{r['mean_speed']:.3f}", f"{r['reward']:.3f}",
              *(f"{w:.3f}" for w in r["weights"].values()), *(f"{v:.2f}" for v in r["share"].values()),
              *(f"+{v}" for v in r["new_points"].values()))


@pytest.mark.slow
@pytest.mark.parametrize("cols", SOME)
def test_practice_lines_and_bar_break_between_fields(stores, tmp_path, cols):
    """The bar too (stderr on the terminal): its label and count whole."""
    text = fits(on_pty(["practice", "--store", _copy(stores / "practiced", tmp_path, "a"), "--runs", 2], cols), cols)
    rows = json_lines(dwl("practice", "--store", _copy(stores / "practiced", tmp_path, "b"), "--runs", 2, "--json").stdout)
    _practice_numbers(text, rows)
    assert re.search(r"practising .*2/2 runs", text), text
    assert (cols < 100) == any(x.startswith("     ") and x.strip()[0].isdigit() for x in text.splitlines())


@pytest.mark.parametrize("cols", ALL_SLOW)
def test_advise_line_breaks_between_fields(stores, tmp_path, cols):
    args = ["advise", "--run", 3, "--advisor", "scripted"]
    text = fits(on_pty([*args, "--store", _copy(stores / "unadvised", tmp_path, "a")], cols), cols)
    _practice_numbers(text, json_lines(dwl(*args, "--store", _copy(stores / "unadvised", tmp_path, "b"), "--json").stdout))


@pytest.mark.parametrize("cols", ALL_SLOW)
def test_evaluate_table_or_its_stacked_rows(stores, cols):
    args = ["evaluate", "--store", stores / "practiced", "--runs", 2, "--conditions", "paper", "--no-record"]
    text = fits(on_pty(args, cols), cols)
    for r in json_lines(dwl(*args, "--json").stdout):
        whole(text, r["condition"], r["weights"], r["n"], f"{r['success_rate']:.3f}", f"{r['distance_mean']:.3f}",
              f"{r['distance_std']:.4f}", f"{r['speed_mean']:.3f}", f"{r['speed_std']:.4f}")
    assert ("Condition: all-learned" in text) == (cols == 60)  # stacked only where the table cannot fit


@pytest.mark.parametrize("cols", ALL_SLOW)
def test_demonstrate_table(stores, tmp_path, cols):
    args = ["demonstrate", "--runs", 2, "--seed", 3, "-q"]
    text = fits(on_pty([*args, "--store", _copy(stores / "demonstrated", tmp_path, "a")], cols), cols)
    for r in json_lines(dwl(*args, "--store", _copy(stores / "demonstrated", tmp_path, "b"), "--json").stdout):
        whole(text, r["run"], r["source"], r["driver"], r["outcome"], r["steps"], f"{r['distance']:.3f}",
              f"{r['mean_speed']:.3f}", f"{r['reward']:.3f}")


@pytest.mark.slow
@pytest.mark.parametrize("cols", [80, 120])
def test_the_table_after_a_keyboard_drive(tmp_path, cols):
    """The screen needs 80x24: the drive at 80 and 120 columns, full speed off the track, kept; the table after
    it shows its driver (the key log's path) and outcome whole."""
    (tmp_path / "robot.toml").write_text("time_limit = 3.0\n")
    text = on_pty(["demonstrate", "--teacher", "keyboard", "--store", "drive", "--robot", "robot.toml", "--pace", 50,
                   "--speed-step", 0.5], cols, [("press an arrow key to start", b"\x1b[A\x1b[A"),
                                               ("Keep this demonstration?", b"y")], cwd=tmp_path)
    after = fits(text[text.rindex("\x1b[?1049l"):], cols)
    run = dwl_store.read_run(tmp_path / "drive", 1)
    whole(after, run.driver, run.episode.outcome, run.episode.steps, f"{run.episode.reward:.3f}")


def _choices(rows: list[str], opt: str) -> str:
    """The types cell of option ``opt`` in --help's rows: its pieces on every line of the option, joined."""
    i = next(i for i, x in enumerate(rows) if opt in x.split()[1:3])
    m = re.match(r"│[\s*]+\S+\s+(\S.*?)\s{2,}(\S)", rows[i])
    assert m, rows[i]
    pieces = [rows[i][m.start(1):m.start(2)].strip()]
    for x in rows[i + 1:]:
        if x[2:m.start(1)].strip():  # the next option
            break
        pieces.append(x[m.start(1):m.start(2)].strip())
    return "".join(pieces)


FEW = ["practice", "evaluate"]


@pytest.mark.slow
@pytest.mark.parametrize("cols, commands", [(60, FEW), pytest.param(60, None, marks=SLOW),
                                            pytest.param(80, FEW, marks=SLOW),
                                            pytest.param(120, FEW, marks=SLOW)])
def test_help_keeps_option_and_choice_names_whole(cols, commands):
    """Each option's names lead its row; a choice's names (``a|b|c``) are whole in its types column.
    ``commands`` None: every command."""
    group = typer.main.get_command(app)
    commands = list(group.commands) if commands is None else commands
    for name in [None, *commands]:
        cmd = group if name is None else group.commands[name]
        text = fits(on_pty([*filter(None, [name]), "--help"], cols), cols)
        if cols < PLAIN_HELP_BELOW:  # click's plain help: "  -q, --quiet METAVAR  help", the names first
            heads = {x.split("  ")[1].strip(): x for x in text.splitlines() if re.match(r"  -", x)}
            for p in cmd.params:
                if p.param_type_name != "option":
                    continue
                head = next((h for h in heads if p.opts[0] in re.split(r"[ ,/]+", h)), None)
                assert head is not None, (name, cols, p.opts)
                assert set(p.opts + p.secondary_opts) <= set(re.split(r"[ ,/]+", head)), (name, cols, head)
                parser = getattr(getattr(getattr(p, "type_descriptor", None), "parameter_info", None), "parser", None)
                if isinstance(parser, Names) and p.metavar is None:  # in the head, or listed in the text
                    row = " ".join(text.split(heads[head], 1)[1].split("\n  -", 1)[0].split())
                    listed = f"One of: {', '.join(parser.names)}." in " ".join(heads[head].split()[len(head.split()):] + [row])
                    assert "|".join(parser.names) in head.split() or listed, (name, cols, head, row)
            continue
        rows = [x for x in text.splitlines() if x.startswith("│")]
        leading = {w for x in rows for w in x.split()[1:4]}
        for p in cmd.params:
            names = [*p.opts, *p.secondary_opts] if p.param_type_name == "option" else [p.metavar or p.name.upper()]
            assert set(names) <= leading, (name, cols, names)
            parser = getattr(getattr(getattr(p, "type_descriptor", None), "parameter_info", None), "parser", None)
            if isinstance(parser, Names) and p.metavar is None:
                assert _choices(rows, p.opts[0]).startswith("|".join(parser.names)), (name, cols, p.opts)
