"""The command line, end to end on tmp_path stores: exit codes, stdout, stderr and the store on disk."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import dwl, raised, refused, store_bytes

from dwl_cli import __version__, store
from dwl_cli.app.common import (
    check_source_name,
    check_sources,
    check_update,
    parallel_options,
    shard_items,
)
from dwl_cli.app.demonstrate import demonstrate
from dwl_cli.app.settings import DemonstrateSettings
from dwl_cli.cli import COMMANDS
from dwl_cli.errors import InputError
from dwl_cli.files.shards import Shard

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def demo_store(expert_demonstrated: Path, copy_store) -> Path:
    """Two expert demonstrations (seed 3), copied for the test to write to."""
    return copy_store(expert_demonstrated)


def test_version_and_help_list_every_command():
    r = dwl("--version")
    assert r.exit_code == 0 and r.stdout.strip() == f"dwl {__version__}"
    r = dwl("--help", env={"COLUMNS": "120"})  # typer's rich panels (plain help below 100 columns: test_widths)
    assert r.exit_code == 0
    listed = [line.split()[1] for line in r.stdout.splitlines() if line.startswith("│ ") and len(line.split()) > 2]
    assert [n for n in listed if n in dict(COMMANDS)] == [name for name, _ in COMMANDS]


def test_help_shows_no_type_for_flags():
    """A flag takes no value: --version, --help show no ``<bool>`` in the type column (each command's help:
    test_contracts)."""
    r = dwl("--help")
    assert r.exit_code == 0 and "--help" in r.stdout
    assert "<bool>" not in r.stdout


def _option_rows(text: str, option: str) -> list[str]:
    """The type column of ``option``'s row in a `--help` table, over the lines it takes (up to the next option)."""
    lines = [line.strip("│ ") for line in text.splitlines()]
    i = next(k for k, line in enumerate(lines) if option in line.split()[:2])
    rows = [lines[i].split(option, 1)[1].split()[0]]
    for line in lines[i + 1 :]:
        if line.startswith(("-", "*")) or not line.strip():
            break
        rows.append(line.split()[0])
    return rows


def test_help_lists_the_choices_of_a_choice_option():
    from dwl_cli.app.plot import FIGURES
    from dwl_cli.experiments.stats import ERROR_BARS

    r = dwl("plot", "--help", env={"COLUMNS": "120"})
    figure = _option_rows(r.stdout, "--figure")
    assert "".join(figure[:3]) == "|".join(FIGURES) and all(len(x) <= 20 for x in figure[:3]), figure
    assert _option_rows(r.stdout, "--error-bars")[0] == "|".join(ERROR_BARS)
    assert "".join(_option_rows(dwl("evaluate", "--help", env={"COLUMNS": "120"}).stdout, "--weights")).startswith("learned|equal|RECOR")  # or a record


def test_merge_help_names_its_arguments_plainly():
    r = dwl("merge", "--help")
    assert r.exit_code == 0
    assert re.search(r"merge \[OPTIONS\] SHARD\.\.\. *$", r.stdout, re.M) and "{SHARD}" not in r.stdout
    assert "list[Path]" not in r.stdout and "SHARD..." in r.stdout.split("Arguments")[1]


def test_help_imports_neither_the_core_nor_the_store():
    """`dwl --help` starts fast: the command modules import their app module inside the command (all but the
    settings, which import only the standard library)."""
    code = ("import sys\nfrom dwl_cli.cli import main\nsys.argv = ['dwl', '--help']\ntry:\n    main()\n"
            "except SystemExit:\n    pass\nprint(' '.join(sorted(sys.modules)), file=sys.stderr)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    loaded = set(r.stderr.split())
    heavy = {"numpy", "scipy", "h5py", "matplotlib", "pydantic", "dwl_cli.store", "dwl_cli.core.policy"}
    heavy |= {m for m in loaded if m.startswith("dwl_cli.app.") and m != "dwl_cli.app.settings"}  # settings: stdlib only
    assert "dwl_cli.cli" in loaded and not heavy & loaded, sorted(heavy & loaded)


def test_python_dash_m_works():
    r = subprocess.run([sys.executable, "-m", "dwl_cli", "--version"], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0 and r.stdout.strip() == f"dwl {__version__}"


def test_demonstrate_creates_store_and_prints_one_line_per_run(tmp_path: Path):
    path = tmp_path / "s.h5"
    r = dwl("demonstrate", "--store", path, "--profile", "expert", "--runs", "3", "--seed", "1", "--json")
    assert r.exit_code == 0, r.stderr
    rows = [json.loads(line) for line in r.stdout.splitlines()]
    assert [row["run"] for row in rows] == [1, 2, 3]
    assert all(row["outcome"] == "success" and row["source"] == "T" for row in rows)
    assert all(abs(row["distance"] - 10.34) < 1e-3 for row in rows)
    s = store.read_summary(path)
    assert s.track.name == "paper" and [x.name for x in s.sources] == ["T"]
    assert s.sources[0].n_points == sum(row["steps"] for row in rows)
    assert [x.run_id for x in s.runs] == [1, 2, 3]
    trace = store.read_run(path, 2)
    assert trace.kind == "demonstration" and trace.seed == 1 and trace.run_index == 2
    assert trace.episode.obs.shape == (rows[1]["steps"], 5) and len(trace.keys) == rows[1]["steps"]


def test_demonstrate_appends_and_continues_numbering(demo_store: Path):
    r = dwl("demonstrate", "--store", demo_store, "--profile", "sloppy", "--source", "S", "--json")
    assert r.exit_code == 0, r.stderr
    assert json.loads(r.stdout)["run"] == 3
    s = store.read_summary(demo_store)
    assert [x.name for x in s.sources] == ["T", "S"]


def test_demonstrate_takes_its_settings_or_their_fields(tmp_path: Path):
    a = demonstrate(tmp_path / "a", DemonstrateSettings(profile="expert", seed=1, bandwidth="0.15"))
    b = demonstrate(tmp_path / "b", profile="expert", seed=1, bandwidth=0.15)
    assert a == b and a[0].driver == "scripted:expert"
    assert store.read_summary(tmp_path / "b").policy.bandwidth == 0.15
    with pytest.raises(TypeError):
        demonstrate(tmp_path / "c", DemonstrateSettings(), runs=2)
    with pytest.raises(TypeError):
        demonstrate(tmp_path / "c", robot_file="robot.toml")
    assert not (tmp_path / "c").exists()


@pytest.mark.slow
def test_same_seed_same_numbers(tmp_path: Path):
    outs = []
    for name in ("a.h5", "b.h5"):
        r = dwl("demonstrate", "--store", tmp_path / name, "--profile", "sloppy", "--runs", "2", "--seed", "9", "--json")
        outs.append(r.stdout)
    assert outs[0] == outs[1]
    r = dwl("demonstrate", "--store", tmp_path / "c.h5", "--profile", "sloppy", "--runs", "2", "--seed", "10", "--json")
    assert r.stdout != outs[0]


def test_table_output_goes_to_stdout(demo_store: Path):
    r = dwl("info", "--store", demo_store)
    assert r.exit_code == 0
    assert "paper" in r.stdout and "teacher" in r.stdout and r.stderr == ""
    r = dwl("info", "--store", demo_store, "--json")
    info = json.loads(r.stdout)
    assert info["runs"] == {"total": 2, "demonstration": 2}
    assert info["sources"][0]["name"] == "T" and info["sources"][0]["points"] > 0
    from dwl_cli import __version__

    assert info["dwl_version"] == info["written_by"] == __version__
    assert f"last written by dwl {__version__}" in dwl("info", "--store", demo_store).stdout


def test_info_shows_normalized_weights_beside_log_w(practiced: Path):
    """Each source's weight w_i / sum_k w_k next to its log w, in the table and in --json."""
    sources = json.loads(dwl("info", "--store", practiced, "--json").stdout)["sources"]
    lw = np.array([src["log_weight"] for src in sources])
    assert len(sources) == 3 and np.ptp(lw) > 0
    expected = np.exp(lw) / np.exp(lw).sum()
    assert [src["weight"] for src in sources] == pytest.approx(expected.tolist(), abs=1e-12)
    assert sum(src["weight"] for src in sources) == pytest.approx(1.0)
    text = dwl("info", "--store", practiced).stdout
    head = next(line for line in text.splitlines() if "Source" in line)
    assert head.index("log w") < head.index("Weight")
    for src, w in zip(sources, expected):
        row = next(line for line in text.splitlines() if line.startswith(f"│ {src['name']} "))
        cells = [c.strip() for c in row.strip("│").split("│")]
        assert cells[4:6] == [f"{src['log_weight']:.3f}", f"{w:.3f}"], row


def test_store_from_env(demo_store: Path):
    r = dwl("info", "--json", env={"DWL_STORE": str(demo_store)})
    assert r.exit_code == 0 and json.loads(r.stdout)["store"] == str(demo_store)


def test_teleop_log_replay_and_pairs_import(tmp_path: Path):
    path = tmp_path / "f.h5"
    r = dwl("demonstrate", "--store", path, "--teacher-file", ROOT / "teachers/example-teleop.jsonl", "--source", "T2", "--json")
    assert r.exit_code == 0, r.stderr
    row = json.loads(r.stdout)
    assert row["driver"] == "teleop:example-teleop.jsonl" and row["outcome"] == "success"
    assert row["episodes"] == 1 and row["steps"] == row["points"] > 0 and row["reward"] > 0
    r = dwl("demonstrate", "--store", path, "--teacher-file", ROOT / "teachers/example-teleop.jsonl", "--source", "T2")
    assert r.exit_code == 0 and all(h in r.stdout for h in ("Run", "Outcome", "Steps", "Reward"))  # a run's table
    for f, src in (("example-pairs.jsonl", "P1"), ("example-pairs.csv", "P2")):
        r = dwl("demonstrate", "--store", path, "--teacher-file", ROOT / "teachers" / f, "--source", src, "--json")
        assert r.exit_code == 0, r.stderr
        row = json.loads(r.stdout)  # the file records no episodes; one step per pair; nothing was run
        assert (row["points"], row["steps"], row["episodes"], row["run"], row["reward"]) == (40, 40, None, None, None)
    r = dwl("demonstrate", "--store", path, "--teacher-file", ROOT / "teachers/example-pairs.csv", "--source", "P3")
    assert r.exit_code == 0 and r.stdout.startswith(f"imported -> {path}\n")
    head, row = r.stdout.splitlines()[2], r.stdout.splitlines()[4]
    assert [c.strip() for c in head.split("┃")[1:-1]] == ["Source", "From", "Episodes", "Steps", "Points"]
    assert [c.strip() for c in row.split("│")[1:-1]] == ["P3", "file:example-pairs.csv", "-", "40", "40"]
    obs1, act1 = store.read_points(path, "P1")
    obs2, act2 = store.read_points(path, "P2")
    assert obs1.shape == (40, 5) and act1.shape == (40, 2)
    assert abs(obs1 - obs2).max() < 1e-3 and abs(act1 - act2).max() < 1e-3


def test_user_track_file_works(tmp_path: Path):
    track = tmp_path / "oval.toml"
    track.write_text(
        'name = "mine"\nwidth = 1.0\n[[pieces]]\ntype = "straight"\nlength = 2.0\n'
        '[[pieces]]\ntype = "arc"\nradius = 1.5\nangle_deg = 90\ndirection = "left"\n'
    )
    r = dwl("demonstrate", "--store", tmp_path / "m.h5", "--track", track, "--profile", "expert", "--json")
    assert r.exit_code == 0, r.stderr
    assert json.loads(r.stdout)["outcome"] == "success"
    assert store.read_summary(tmp_path / "m.h5").track.name == "mine"


# ---------------------------------------------------------------- bad input: exit 2, one line, store untouched


def _bad(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize(
    "args_fn, words",
    [
        (lambda d: ["--track", "nosuch"], ["unknown track 'nosuch'", "paper"]),
        (lambda d: ["--profile", "nosuch"], ["unknown teacher profile 'nosuch'", "expert"]),
        (lambda d: ["--track", _bad(d, "t.toml", "width = [1\n")], ["t.toml", "not valid TOML"]),
        (lambda d: ["--track", _bad(d, "t.toml", 'width = nan\n[[pieces]]\ntype="straight"\nlength=1\n')], ["t.toml", "width"]),
        (lambda d: ["--track", _bad(d, "t.toml", 'width = 1\n[[pieces]]\ntype="arc"\nradius=-1\nangle_deg=90\ndirection="left"\n')], ["t.toml", "pieces[0].radius"]),
        (lambda d: ["--profile", _bad(d, "p.toml", 'press_rate = inf\nspeed_step=0.1\nturn_step=0.1\nspeed_factor=1\n')], ["p.toml", "press_rate"]),
        (lambda d: ["--teacher-file", _bad(d, "log.jsonl", '{"keys": ["up"]}\n{"keys": ["jump"]}\n')], ["log.jsonl", "line 2", "keys"]),
        (lambda d: ["--teacher-file", _bad(d, "log.jsonl", '{"format": "dwl-teleop", "speed_step": NaN}\n')], ["log.jsonl", "line 1", "NaN"]),
        (lambda d: ["--teacher-file", _bad(d, "pairs.jsonl", '{"z": [1, 1, 1, 1, 0], "a": [0.5, NaN]}\n')], ["pairs.jsonl", "line 1", "NaN"]),
        (lambda d: ["--teacher-file", _bad(d, "pairs.csv", "lr,cr,rr,ratio,flag,v_target,omega\n1,1,1,1,0,0.5,inf\n")], ["pairs.csv", "line 2", "omega"]),
        (lambda d: ["--teacher-file", _bad(d, "empty.jsonl", "")], ["empty.jsonl", "empty"]),
        (lambda d: ["--teacher-file", d], [str("is a directory")]),
        (lambda d: ["--track", "chicane"], ["made for track 'paper'"]),
        (lambda d: ["--source", "a b"], ["--source", "not a valid source name"]),
    ],
)
def test_bad_input_leaves_store_untouched(demo_store: Path, tmp_path: Path, args_fn, words):
    before = store_bytes(demo_store)
    r = dwl("demonstrate", "--store", demo_store, *args_fn(tmp_path))
    refused(r, *words)
    assert store_bytes(demo_store) == before


def test_bad_input_creates_no_store(tmp_path: Path):
    r = dwl("demonstrate", "--store", tmp_path / "new", "--track", "nosuch")
    refused(r, "nosuch")
    assert not (tmp_path / "new").exists()


def test_missing_store_and_not_a_store(tmp_path: Path):
    refused(dwl("info", "--store", tmp_path / "none"), "none", "no such store")
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"\x89HDF\r\n garbage" * 10)
    before = junk.read_bytes()
    refused(dwl("info", "--store", junk), "junk.h5", "not a dwl store")
    refused(dwl("demonstrate", "--store", junk, "--profile", "expert"), "junk.h5", "not a dwl store")
    assert junk.read_bytes() == before


@pytest.mark.parametrize("args, words", [
    (["demonstrate", "--runs", "0"], ["--runs", "dwl demonstrate --help"]),
    (["demonstrate", "--bogus"], ["--bogus"]),
    (["evaluate", "--workers", "x"], ["--workers"]),
    (["nosuch"], ["nosuch"]),
])
def test_usage_errors_are_one_line(tmp_path: Path, args, words):
    r = dwl(*args)
    refused(r, *words)


# ---------------------------------------------------------------- the app layer names the options, not the core
@pytest.mark.parametrize("call, words", [
    (lambda: check_update(rule="sideways"), ["--update", "'sideways'", "paper, baseline, normalized"]),
    (lambda: check_update(eta=float("nan")), ["--eta", "positive finite"]),
    (lambda: check_update(eta=0.0), ["--eta"]),
    (lambda: check_update(entry="two"), ["--entry-weight", "mean or one", "'two'"]),
    (lambda: check_sources({"T": (np.zeros((3, 5)), np.zeros((3, 2))), "E": (np.zeros((0, 5)), np.zeros((0, 2)))}, ["Z"]),
     ["--sources", "no source 'Z'", "T, E"]),
    (lambda: check_sources({"E": (np.zeros((0, 5)), np.zeros((0, 2)))}, ["E"]), ["--sources", "'E' has no data points"]),
    (lambda: parallel_options(1, None, "3/2", None), ["--shard", "0 <= I < N", "'3/2'"]),
    (lambda: parallel_options(0, None, None, None), ["--workers"]),
    (lambda: shard_items(Shard(1, 3), range(2), "runs"), ["--shard 1/3", "3 shards for 2 runs"]),
    (lambda: check_source_name("a b", "--confirm-source"), ["--confirm-source", "'a b'"]),
])
def test_the_app_layer_names_the_option(call, words):
    refused(raised(InputError, call), *words)


@pytest.mark.parametrize("args, where", [(["--badopt"], "dwl"), (["info", "--badopt"], "dwl info"),
                                         (["nosuchcommand"], "dwl")])
def test_a_usage_error_is_one_line_and_exit_2_at_every_level(args, where):
    r = dwl(*args)
    assert r.exit_code == 2 and r.stdout == ""
    assert r.stderr.startswith("dwl: error: ") and r.stderr.count("\n") == 1 and f"(see '{where} --help')" in r.stderr
    assert "╭" not in r.stderr
