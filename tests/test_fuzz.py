"""Bad input, fuzzed: malformed and adversarial track files, teacher profiles, teleop logs, recorded pairs,
advice files and store files.

Every example must give exit code 2 and one `dwl: error:` line naming the file, never a traceback,
and leave the store byte-for-byte unchanged (``dwl check`` on a damaged store: exit 1 or 2, the
store unchanged).  Each strategy makes only inputs that are wrong: random bytes, empty files, a
directory, a cut inside a line, and a valid file with one field set to NaN, infinity, a huge
number, a wrong type or an unknown key.
"""

from __future__ import annotations

import itertools
import json
import math
import shutil
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
from helpers import dwl, refused
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]
FUZZ = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
SHORT_TRACK = {"name": "short", "width": 0.8, "start": {"x": 0.0, "y": 0.0, "heading_deg": 0.0},
               "pieces": [{"type": "straight", "length": 1.0},
                          {"type": "arc", "radius": 1.0, "angle_deg": 60.0, "direction": "left"},
                          {"type": "straight", "length": 0.5}]}
# values no numeric field of a track or profile accepts
BAD_NUMBERS = [math.nan, math.inf, -math.inf, 1e308, -1e308, 1e300, "1.5", True, [1.0], {"a": 1}]
_names = itertools.count()




@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    """A directory with ``base.h5``: a demonstration (run 1) and an unadvised practice run (2) on a short track."""
    d = tmp_path_factory.mktemp("fuzz")
    (d / "short.toml").write_text(to_toml(SHORT_TRACK))
    base = d / "base.h5"
    assert dwl("demonstrate", "--store", base, "--track", d / "short.toml", "--seed", 1).exit_code == 0
    assert dwl("practice", "--store", base, "--runs", 1, "--advisor", "none").exit_code == 0
    return d


def store_copy(work: Path) -> Path:
    p = work / f"store-{next(_names)}.h5"
    shutil.copyfile(work / "base.h5", p)
    return p


def write_input(work: Path, content: bytes | None, suffix: str) -> Path:
    """``content`` as a new file (None: a directory in place of the file)."""
    p = work / f"input-{next(_names)}{suffix}"
    if content is None:
        p.mkdir()
    else:
        p.write_bytes(content)
    return p


def assert_refused_unchanged(work: Path, args_fn, content: bytes | None, suffix: str) -> None:
    path = store_copy(work)
    before = path.read_bytes()
    bad = write_input(work, content, suffix)
    r = dwl(*args_fn(path, bad))
    refused(r, str(bad))
    assert path.read_bytes() == before
    assert [p.name for p in work.iterdir() if p.name.endswith(".tmp")] == []


# ---------------------------------------------------------------- generic garbage
def garbage(valid: bytes, toml: bool = False) -> st.SearchStrategy[bytes | None]:
    """Random bytes, an empty or blank file, a directory, and ``valid`` cut inside its last line.

    The cut keeps 1 to len - 1 characters of a JSON line (never valid JSON), and of a TOML line only
    its key, up to the ``=`` (never valid TOML; a cut value such as ``0.5`` -> ``0`` could be valid).
    """
    head, _, last = valid.rstrip(b"\n").rpartition(b"\n")
    keep = last.index(b"=") + 1 if toml else len(last) - 1
    cut = st.integers(1, max(1, keep)).map(lambda k: head + b"\n" + last[:k])
    noise = st.binary(min_size=1, max_size=200).filter(lambda b: not _parses(b, toml))
    return st.one_of(noise, st.sampled_from([b"", b"\n\n  \n", None]), cut, st.sampled_from(past_limits(toml)))


def past_limits(toml: bool) -> list[bytes]:
    """Text past what a parser can take: nesting deeper than Python's recursion limit, and an integer past
    its digit limit (both parse errors of a kind, not a crash)."""
    deep, digits = "[" * 50_000 + "]" * 50_000, "1" * (sys.get_int_max_str_digits() + 1)
    if toml:
        return [f"name = 'x'\nwidth = {deep}\n".encode(), f"name = 'x'\nwidth = {digits}\n".encode()]
    return [deep.encode(), f"[{digits}]".encode(), f'{{"run": {digits}}}'.encode()]


def _parses(b: bytes, toml: bool) -> bool:
    """Whether random bytes happen to be TOML / JSON (Hypothesis mines this file's literals)."""
    try:
        text = b.decode()
    except UnicodeDecodeError:
        return False
    tries = [tomllib.loads] if toml else [json.loads, lambda t: [json.loads(x) for x in t.splitlines() if x.strip()]]
    for parse in tries:
        try:
            parse(text)
            return True
        except ValueError:
            pass
    return False


def with_field(doc, path: tuple, value):
    doc = json.loads(json.dumps(doc))
    node = doc
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    return doc


# ---------------------------------------------------------------- TOML (tracks, teacher profiles)
def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, (int, str)):
        return str(v) if isinstance(v, int) else json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(map(toml_value, v)) + "]"
    return "{" + ", ".join(f"{k} = {toml_value(x)}" for k, x in v.items()) + "}"


def to_toml(doc: dict) -> str:
    lines, tables = [], []
    for k, v in doc.items():
        if k == "start" and isinstance(v, dict):
            tables.append(("[start]", v))
        elif k == "pieces" and isinstance(v, list) and all(isinstance(x, dict) for x in v):
            tables += [("[[pieces]]", x) for x in v]
        else:
            lines.append(f"{k} = {toml_value(v)}")
    for head, table in tables:
        lines += [head] + [f"{k} = {toml_value(x)}" for k, x in table.items()]
    return "\n".join(lines) + "\n"


TRACK_FIELDS = [("width",), ("start", "x"), ("start", "y"), ("start", "heading_deg"), ("pieces", 0, "length"),
                ("pieces", 1, "radius"), ("pieces", 1, "angle_deg"), ("pieces", 2, "length")]
bad_track = st.one_of(
    st.builds(with_field, st.just(SHORT_TRACK), st.sampled_from(TRACK_FIELDS), st.sampled_from(BAD_NUMBERS)),
    st.builds(with_field, st.just(SHORT_TRACK), st.just(("pieces", 1, "direction")), st.sampled_from(["up", 1, True, ""])),
    st.builds(with_field, st.just(SHORT_TRACK), st.just(("pieces", 0, "type")), st.sampled_from(["spiral", 3, False])),
    st.builds(with_field, st.just(SHORT_TRACK), st.sampled_from([("name",), ("pieces",), ("start",)]),
              st.sampled_from([1, True, [], "", 2.5])),
    st.builds(with_field, st.just(SHORT_TRACK), st.sampled_from([("bogus",), ("start", "z"), ("pieces", 0, "radius")]),
              st.just(1.0)),
).map(lambda d: to_toml(d).encode()) | garbage(to_toml(SHORT_TRACK).encode(), toml=True)


@FUZZ
@given(content=bad_track)
def test_fuzzed_track_files(work: Path, content):
    assert_refused_unchanged(work, lambda s, f: ["demonstrate", "--store", s, "--track", f], content, ".toml")


NOVICE = tomllib.loads((ROOT / "teachers/novice.toml").read_text())
PROFILE_NUMBERS = [k for k, v in NOVICE.items() if isinstance(v, float)]
bad_profile = st.one_of(
    st.builds(with_field, st.just(NOVICE), st.sampled_from(PROFILE_NUMBERS).map(lambda k: (k,)),
              st.sampled_from(BAD_NUMBERS + [-1.0, -0.5])),
    st.builds(with_field, st.just(NOVICE), st.sampled_from([("name",), ("description",)]), st.sampled_from([1, True, [], 0.5])),
    st.builds(with_field, st.just(NOVICE), st.sampled_from([("bogus",), ("pressrate",)]), st.just(6.0)),
).map(lambda d: to_toml(d).encode()) | garbage((ROOT / "teachers/novice.toml").read_bytes(), toml=True)


@FUZZ
@given(content=bad_profile)
def test_fuzzed_teacher_profiles(work: Path, content):
    assert_refused_unchanged(work, lambda s, f: ["demonstrate", "--store", s, "--profile", f], content, ".toml")


@FUZZ
@given(content=bad_profile)
def test_fuzzed_judge_profiles(work: Path, content):
    assert_refused_unchanged(work, lambda s, f: ["practice", "--store", s, "--runs", 1, "--judge", f], content, ".toml")


# ---------------------------------------------------------------- JSON Lines (teleop logs, recorded pairs)
def jsonl(objs) -> bytes:
    return ("\n".join(o if isinstance(o, str) else json.dumps(o) for o in objs) + "\n").encode()


def replace_line(objs: list, i: int, obj) -> list:
    out = list(objs)
    out[i % len(out)] = obj
    return out


TELEOP = [json.loads(line) for line in (ROOT / "teachers/example-teleop.jsonl").read_text().splitlines()[:40]]
BAD_JSON_VALUES = [math.nan, math.inf, -math.inf, 1e308, -1.0, 0, "0.1", True, None, [], {}]
bad_teleop = st.one_of(
    st.builds(lambda k, v: jsonl([with_field(TELEOP[0], (k,), v)] + TELEOP[1:]),
              st.sampled_from(["speed_step", "turn_step"]), st.sampled_from(BAD_JSON_VALUES)),
    st.builds(lambda i, v: jsonl(replace_line(TELEOP, i, v)), st.integers(1, 39),
              st.sampled_from([{"keys": ["jump"]}, {"keys": "up"}, {"keys": [1]}, {"keys": None}, {},
                               {"keys": [], "speed": 1}, [["up"]], 3, "up", TELEOP[0], "{not json", "NaN"])),
    st.builds(lambda v: jsonl([{"format": v}] + TELEOP[1:]), st.sampled_from(["dwl-pairs", 1, None])),
    st.builds(lambda k: jsonl([with_field(TELEOP[0], (k,), 1)] + TELEOP[1:]), st.sampled_from(["bogus", "steps"])),
) | garbage(jsonl(TELEOP))


@FUZZ
@given(content=bad_teleop)
def test_fuzzed_teleop_logs(work: Path, content):
    assert_refused_unchanged(work, lambda s, f: ["demonstrate", "--store", s, "--teacher", "file", "--teacher-file", f],
                             content, ".jsonl")


PAIRS = [json.loads(line) for line in (ROOT / "teachers/example-pairs.jsonl").read_text().splitlines()[:20]]
bad_pairs = st.one_of(
    st.builds(lambda i, key, j, v: jsonl(replace_line(PAIRS, i, with_field(PAIRS[i % 20], (key, j), v))),
              st.integers(0, 19), st.sampled_from(["z", "a"]), st.integers(0, 1),
              st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308, 1e400, 11.0, -3.0, "0.5", True, None, [0.1]])),
    st.builds(lambda i, v: jsonl(replace_line(PAIRS, i, v)), st.integers(1, 19),
              st.sampled_from([{"z": [0.5] * 4, "a": [0.1, 0.0]}, {"z": [0.5] * 5, "a": [0.1]}, {"z": [0.5] * 5},
                               {"z": [0.5] * 5, "a": [0.1, 0.0], "t": 1}, {"z": "0.5", "a": [0.1, 0.0]},
                               [[0.5] * 5, [0.1, 0.0]], 7, "{broken"])),
) | garbage(jsonl(PAIRS))


@FUZZ
@given(content=bad_pairs)
def test_fuzzed_recorded_pairs_jsonl(work: Path, content):
    assert_refused_unchanged(work, lambda s, f: ["demonstrate", "--store", s, "--teacher", "file", "--teacher-file", f],
                             content, ".jsonl")


CSV = (ROOT / "teachers/example-pairs.csv").read_text().splitlines()[:20]


def csv_with(i: int, j: int, cell: str) -> bytes:
    rows = [line.split(",") for line in CSV]
    rows[i][j] = cell
    return ("\n".join(",".join(r) for r in rows) + "\n").encode()


bad_csv = st.one_of(
    st.builds(csv_with, st.integers(1, 19), st.integers(0, 6),
              st.sampled_from(["nan", "inf", "-inf", "NaN", "1e400", "1e308", "-5", "abc", "", "0x1p3", "true"])),
    st.builds(csv_with, st.just(0), st.integers(0, 6), st.sampled_from(["x", "LR", "omega2"])),
    st.builds(lambda i: ("\n".join(CSV[:i] + [CSV[i].rsplit(",", 1)[0]] + CSV[i + 1:]) + "\n").encode(), st.integers(1, 19)),
    st.builds(lambda i: ("\n".join(CSV[:i] + [CSV[i] + ",0.1"] + CSV[i + 1:]) + "\n").encode(), st.integers(1, 19)),
    st.sampled_from([b"", b"lr,cr,rr,ratio,flag,v_target,omega\n", None, b"\xff\xfe\x00garbage"]),
    st.binary(min_size=1, max_size=200),
)


@FUZZ
@given(content=bad_csv)
def test_fuzzed_recorded_pairs_csv(work: Path, content):
    assert_refused_unchanged(work, lambda s, f: ["demonstrate", "--store", s, "--teacher", "file", "--teacher-file", f],
                             content, ".csv")


# ---------------------------------------------------------------- advice files
ADVICE = [{"run": 2, "start": 0, "end": 10, "confirm": True},
          {"run": 2, "start": 20, "end": 30, "operator": "turn", "direction": "more"}]
bad_advice = st.one_of(
    st.builds(lambda i, k, v: json.dumps([with_field(ADVICE[i], (k,), v) if n == i else e for n, e in enumerate(ADVICE)]).encode(),
              st.integers(0, 1), st.sampled_from(["run", "start", "end"]),
              st.sampled_from([math.nan, math.inf, 1e308, 1e400, 2.5, -1, "2", True, None, [], {}])),
    st.builds(lambda v: json.dumps([ADVICE[0], with_field(ADVICE[1], ("end",), v)]).encode(), st.sampled_from([10**30, 0, 15, 5000])),
    st.builds(lambda k, v: json.dumps([ADVICE[0], with_field(ADVICE[1], (k,), v)]).encode(),
              st.sampled_from(["operator", "direction", "confirm", "weight"]), st.sampled_from(["warp", 1, False, "less "])),
    st.builds(lambda k: json.dumps([ADVICE[0], with_field(ADVICE[1], (k,), None)]).encode(), st.sampled_from(["operator", "direction"])),
    st.builds(lambda v: json.dumps([with_field(ADVICE[0], ("confirm",), v), ADVICE[1]]).encode(), st.sampled_from([False, 1, "yes", None])),
    st.sampled_from([b"{}", b"3", b'"advice"', b"[]", b"[1]", b"[[]]", b"null", b"[NaN]", b'[{"run": 2}]']),
) | garbage(json.dumps(ADVICE).encode())


@FUZZ
@given(content=bad_advice)
def test_fuzzed_advice_files(work: Path, content):
    assert_refused_unchanged(work, lambda s, f: ["advise", "--store", s, "--run", 2, "--file", f], content, ".json")


# ---------------------------------------------------------------- store files
COMMANDS = [["info"], ["practice", "--runs", 1], ["demonstrate"], ["evaluate", "--runs", 1],
            ["relearn-weights", "--runs", 1, "--repeats", 1], ["advise", "--run", 2, "--advisor", "scripted"]]


def _bytes_store(kind: str, n: int, base: bytes) -> bytes | None:
    rng = np.random.default_rng(n)
    if kind == "random":
        return rng.bytes(n % 5000 + 1)
    if kind == "truncated":
        return base[: n % (len(base) - 1)]
    if kind == "hdf5-signature-then-garbage":
        return base[:8] + rng.bytes(n % 3000 + 1)
    return {"empty": b"", "directory": None}[kind]


@FUZZ
@given(kind=st.sampled_from(["random", "truncated", "hdf5-signature-then-garbage", "empty", "directory"]),
       n=st.integers(0, 10**6), command=st.sampled_from(COMMANDS + [["check"]]))
def test_fuzzed_store_bytes(work: Path, kind: str, n: int, command):
    content = _bytes_store(kind, n, (work / "base.h5").read_bytes())
    path = write_input(work, content, ".h5")
    r = dwl(*command, "--store", path)
    refused(r, str(path))
    if content is not None:
        assert path.read_bytes() == content
    assert [p.name for p in work.iterdir() if p.name.endswith(".tmp")] == []


def _tamper(f: h5py.File, kind: str, value, i: int) -> None:
    if kind == "schema_version":
        f.attrs["schema_version"] = value
    elif kind == "log_weight":
        f["sources/T"].attrs["log_weight"] = value
    elif kind in ("obs", "act"):
        a = f[f"sources/T/{kind}"][()]
        if isinstance(value, float):
            a.flat[i % a.size] = value
        else:
            a = a[:, :-1] if value == "short rows" else a[:-1] if value == "short column" else a.astype(np.float32).astype("S8")
        del f[f"sources/T/{kind}"]
        f.create_dataset(f"sources/T/{kind}", data=a)
    elif kind == "run array":
        a = f[f"runs/000002/{value}"]
        a[i % a.shape[0]] = np.nan if i % 2 else -np.inf
    elif kind == "missing attribute":
        del (f["sources/T"] if value.startswith("source") else f).attrs[value.split(" ")[-1]]
    elif kind == "JSON past the parser's limits":
        f.attrs[value] = past_limits(toml=False)[i % 2].decode()


TAMPERING = st.one_of(
    st.tuples(st.just("schema_version"), st.sampled_from([0, 3, 99, -1])),  # versions this dwl does not read
    st.tuples(st.just("log_weight"), st.sampled_from([math.nan, math.inf, -math.inf, "heavy"])),
    st.tuples(st.sampled_from(["obs", "act"]), st.sampled_from([math.nan, math.inf, -math.inf, "short rows", "short column", "strings"])),
    st.tuples(st.just("run array"), st.sampled_from(["obs", "act", "pose", "speed", "progress", "p", "log_weights_after"])),
    st.tuples(st.just("missing attribute"), st.sampled_from(["source kind", "source log_weight", "store track", "store policy"])),
    st.tuples(st.just("JSON past the parser's limits"), st.sampled_from(["track", "robot", "policy"])),
)


@FUZZ
@given(tamper=TAMPERING, i=st.integers(0, 10**6), command=st.sampled_from(COMMANDS[1:4]))
def test_fuzzed_store_contents(work: Path, tamper, i: int, command):
    """Hand-edited values no dwl writes: refused by every command that reads them, and `dwl check` lists them."""
    path = store_copy(work)
    with h5py.File(path, "r+") as f:
        _tamper(f, *tamper, i)
    before = path.read_bytes()
    r = dwl(*command, "--store", path)
    refused(r, str(path))
    r = dwl("check", "--store", path)
    assert r.exit_code in (1, 2) and "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1
    if r.exit_code == 1:
        assert any(line.startswith("problem: ") for line in r.stdout.splitlines())
    assert path.read_bytes() == before


@pytest.fixture(scope="module")
def small_store(tmp_path_factory) -> Path:
    """A store made as ``work``'s base.h5 is, with chunks of 16 points instead of 4096: a 90 kB file that is
    mostly HDF5's own structures (object headers, attributes, B-trees, heaps), so that random bytes hit them."""
    d = tmp_path_factory.mktemp("small")
    (d / "short.toml").write_text(to_toml(SHORT_TRACK))
    path = d / "small.h5"
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr("dwl_cli.store.writer.CHUNK", 16)
        assert dwl("demonstrate", "--store", path, "--track", d / "short.toml", "--seed", 1).exit_code == 0
        assert dwl("practice", "--store", path, "--runs", 1, "--advisor", "none").exit_code == 0
    assert dwl("check", "--store", path).exit_code == 0 and path.stat().st_size < 150_000
    return path


FLIPS = 40


def test_check_and_info_never_crash_on_flipped_bytes(small_store: Path, tmp_path: Path):
    """Issue 15, item 6: 32 random bytes at a random offset, 40 times (seeded): `dwl check` lists problems (exit 1)
    or refuses the file in one line (exit 2), `dwl info` reads it or refuses it; neither ever raises."""
    base = small_store.read_bytes()
    rng = np.random.default_rng(15)
    seen = set()
    for i in range(FLIPS):
        at = int(rng.integers(0, len(base) - 32))
        content = base[:at] + rng.bytes(32) + base[at + 32:]
        path = tmp_path / f"flip-{i}.h5"
        path.write_bytes(content)
        for command in ("check", "info"):
            r = dwl(command, "--store", path)
            where = (i, at, command, r.stderr)
            assert r.exception is None or isinstance(r.exception, SystemExit), (*where, repr(r.exception))
            assert r.exit_code in ((0, 1, 2) if command == "check" else (0, 2)), where
            assert "Traceback" not in r.stderr and "internal error" not in r.stderr, where
            if r.exit_code == 2:  # not a readable dwl store: one line naming it
                refused(r, str(path))
            elif r.exit_code == 1:  # check: the problems on stdout, one line on stderr
                assert len(r.stderr.strip().splitlines()) == 1 and r.stderr.startswith("dwl: error: "), where
                assert any(line.startswith("problem: ") for line in r.stdout.splitlines()), where
            seen.add((command, r.exit_code))
        assert path.read_bytes() == content
        path.unlink()
    assert {("check", 1), ("check", 2), ("info", 2)} <= seen  # the flips reached more than the points


# ---------------------------------------------------------------- values past the models' sane bounds, and counts
TINY_NUMBERS = [1e-12, 5e-324, 0.0099]
LONG_THIN = {**SHORT_TRACK, "width": 0.01, "pieces": [{"type": "straight", "length": 1e4}] * 20}


@pytest.mark.parametrize("content", [
    *(to_toml(with_field(SHORT_TRACK, ("width",), v)) for v in TINY_NUMBERS),
    to_toml(LONG_THIN),  # a corridor that narrow over 200 km: more overlap-check points than MAX_CHECK_POINTS
])
def test_a_corridor_too_thin_for_its_length_is_refused_with_its_bound(work: Path, content: str):
    assert_refused_unchanged(work, lambda s, f: ["demonstrate", "--store", s, "--track", f], content.encode(), ".toml")


@pytest.mark.parametrize("rate", TINY_NUMBERS[:2])
def test_a_press_rate_near_zero_is_refused_with_its_bound(work: Path, rate: float):
    content = to_toml(with_field(NOVICE, ("press_rate",), rate)).encode()
    assert_refused_unchanged(work, lambda s, f: ["demonstrate", "--store", s, "--profile", f], content, ".toml")


@pytest.mark.parametrize("args", [
    ["evaluate", "--runs", 10**12], ["practice", "--runs", 10**6], ["demonstrate", "--runs", 10**6],
    ["relearn-weights", "--runs", 1, "--repeats", 10**9], ["relearn-weights", "--runs", 10**9],
    ["evaluate", "--sources", ""],
])
def test_counts_past_what_one_command_runs_are_refused(work: Path, args: list):
    path = store_copy(work)
    before = path.read_bytes()
    refused(dwl(args[0], "--store", path, *args[1:]), "expected")
    assert path.read_bytes() == before


def test_reproduce_refuses_counts_past_its_bound(tmp_path: Path):
    for option in ("--seeds", "--practice-runs", "--eval-runs", "--relearn-runs", "--relearn-repeats"):
        refused(dwl("reproduce", "--out", tmp_path / "r", option, 10**7), option, "expected at most 10000")
    assert not (tmp_path / "r").exists()
