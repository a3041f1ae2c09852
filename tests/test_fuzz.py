"""Bad input, fuzzed: malformed and adversarial track files, teacher profiles, teleop logs, recorded pairs,
advice files, and stores: paths that are not stores, log entries with garbage bodies, flipped bytes.

Every bad input file must give exit code 2 and one `dwl: error:` line naming the file, never a traceback,
and leave the store's directory byte-for-byte unchanged.  Each strategy makes only inputs that are wrong:
random bytes, empty files, a directory, a cut inside a line, and a valid file with one field set to NaN,
infinity, a huge number, a wrong type or an unknown key.  A store with one byte flipped anywhere is called
damaged by ``dwl check`` (or reads exactly as before), and no writer adds to it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import dwl, refused
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dwl_cli import store
from dwl_cli.app.check import check_store
from dwl_cli.errors import InputError, StoreError
from dwl_cli.store.catalog import seal
from dwl_cli.store.schema import CHECKPOINT_EVERY

RECORD_KINDS = ("import", "feedback", "evaluation", "relearn", "weights")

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
    """A directory with the store ``base``: a demonstration (run 1) and an unadvised practice run (2) on a short track."""
    d = tmp_path_factory.mktemp("fuzz")
    (d / "short.toml").write_text(to_toml(SHORT_TRACK))
    base = d / "base"
    assert dwl("demonstrate", "--store", base, "--track", d / "short.toml", "--seed", 1).exit_code == 0
    assert dwl("practice", "--store", base, "--runs", 1, "--advisor", "none").exit_code == 0
    return d


def store_copy(work: Path, base: str = "base") -> Path:
    p = work / f"store-{next(_names)}"
    shutil.copytree(work / base, p)
    return p


def tree(path: Path) -> dict[str, bytes]:
    """Every file under ``path`` (relative name -> bytes); a directory holding none maps to {}."""
    return {str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file()}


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
    before = tree(path)
    bad = write_input(work, content, suffix)
    r = dwl(*args_fn(path, bad))
    refused(r, str(bad))
    assert tree(path) == before
    shutil.rmtree(path)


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
@pytest.mark.slow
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
@pytest.mark.slow
def test_fuzzed_teacher_profiles(work: Path, content):
    assert_refused_unchanged(work, lambda s, f: ["demonstrate", "--store", s, "--profile", f], content, ".toml")


@FUZZ
@given(content=bad_profile)
@pytest.mark.slow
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
@pytest.mark.slow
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
@pytest.mark.slow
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
@pytest.mark.slow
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
@pytest.mark.slow
def test_fuzzed_advice_files(work: Path, content):
    assert_refused_unchanged(work, lambda s, f: ["advise", "--store", s, "--run", 2, "--file", f], content, ".json")


# ---------------------------------------------------------------- paths that are not stores
COMMANDS = [["info"], ["practice", "--runs", 1], ["demonstrate"], ["evaluate", "--runs", 1],
            ["relearn-weights", "--runs", 1, "--repeats", 1], ["advise", "--run", 2, "--advisor", "scripted"], ["check"]]
NOT_STORES = ["random bytes", "a cut data file", "HDF5 signature, then garbage", "an empty file", "an entry of random bytes",
              "a cut entry", "an entry that is a directory", "an entry that is a FIFO", "an entry past the size limit"]


def entry_name(version: int, checkpoint: bool = False) -> str:
    return f"log/{version:020d}{'.checkpoint' if checkpoint else ''}.json"


def not_a_store(work: Path, kind: str, n: int) -> Path:
    """A path given as --store that is no sound store: a file, or a directory whose log's first entry is ``kind``."""
    rng = np.random.default_rng(n)
    base = work / "base"
    data = next((base / "data").iterdir()).read_bytes()
    entry = (base / entry_name(1)).read_bytes()
    files = {"random bytes": rng.bytes(n % 5000 + 1), "a cut data file": data[: n % (len(data) - 1)],
             "HDF5 signature, then garbage": data[:8] + rng.bytes(n % 3000 + 1), "an empty file": b""}
    path = work / f"not-a-store-{next(_names)}"
    if kind in files:
        path.write_bytes(files[kind])
        return path
    (path / "log").mkdir(parents=True)
    first = path / entry_name(1)
    if kind == "an entry of random bytes":
        first.write_bytes(rng.bytes(n % 5000))
    elif kind == "a cut entry":
        first.write_bytes(entry[: n % (len(entry) - 1)])
    elif kind == "an entry that is a directory":
        first.mkdir()
    elif kind == "an entry that is a FIFO" and hasattr(os, "mkfifo"):
        os.mkfifo(first)
    else:  # one byte past the limit, as a sparse file (nothing is read)
        with open(first, "wb") as f:
            f.truncate(256 * 2**20 + 1)
    return path


@FUZZ
@given(kind=st.sampled_from(NOT_STORES), n=st.integers(0, 10**6), command=st.sampled_from(COMMANDS))
@pytest.mark.slow
def test_what_is_not_a_store_is_refused_by_every_command(work: Path, kind: str, n: int, command):
    """Refused in one line naming the path (exit 2; `dwl check` may list the log's problem instead, exit 1), never
    read whole, never hung on, never changed."""
    path = not_a_store(work, kind, n)
    before = state_of(path)
    r = dwl(*command, "--store", path)
    if command == ["check"] and r.exit_code == 1:  # a log it cannot read: the problem listed, one error line
        assert [line for line in r.stdout.splitlines() if line.startswith("problem: log/")], r.stdout
        assert len(r.stderr.strip().splitlines()) == 1 and r.stderr.startswith("dwl: error: ") and str(path) in r.stderr
    else:
        refused(r, str(path))
    assert state_of(path) == before
    shutil.rmtree(path) if path.is_dir() else path.unlink()


def state_of(path: Path) -> dict[str, tuple]:
    """Every file at or under ``path``: its kind, size and modification time, and its bytes if under 1 MB."""
    out = {}
    for p in [path, *sorted(path.rglob("*"))]:
        st = p.lstat()
        out[str(p.relative_to(path))] = (st.st_mode, st.st_size, st.st_mtime_ns,
                                         p.read_bytes() if p.is_file() and not p.is_fifo() and st.st_size < 2**20 else None)
    return out


# ---------------------------------------------------------------- log entries with garbage bodies
READ_ERRORS = (StoreError, InputError)
json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**70), 2**70) | st.sampled_from([0, 1, -1, 2, 3, 10**6])
    | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=12)
    | st.sampled_from(["T", "C", "A", "practice", "demonstration", "paper", "data/" + "0" * 32 + ".h5", "0" * 64]),
    lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=8) | st.sampled_from(["T", "run", "kind"]), c, max_size=4),
    max_leaves=12)


def paths_of(x, at: tuple = ()) -> list[tuple]:
    """Every place in a JSON document: the keys and indices that lead to it."""
    out = [at]
    if isinstance(x, dict):
        for k, v in x.items():
            out += paths_of(v, (*at, k))
    elif isinstance(x, list):
        for i, v in enumerate(x):
            out += paths_of(v, (*at, i))
    return out


def mutated(doc: dict, at: tuple, op: str, value):
    """``doc`` with the value at ``at`` replaced by ``value``, deleted, or given a new key."""
    doc = json.loads(json.dumps(doc))
    if not at:
        return value if op == "replace" else doc
    node = doc
    for key in at[:-1]:
        node = node[key]
    if op == "replace":
        node[at[-1]] = value
    elif op == "delete":
        del node[at[-1]]
    elif isinstance(node[at[-1]], dict):
        node[at[-1]]["bogus"] = value
    return doc


def seal_entry(path: Path, version: int, body: bytes) -> str:
    """Write entry ``version`` as ``body`` with its checksum; return the SHA-256 of ``body``."""
    (path / entry_name(version)).write_bytes(seal(body))
    return hashlib.sha256(body).hexdigest()


def rechain(path: Path, version: int, sha: str) -> None:
    """Re-seal the entries after ``version`` so that the chain holds from ``sha`` (the SHA-256 of ``version``'s body)."""
    v = version + 1
    while (path / entry_name(v)).exists():
        doc = json.loads((path / entry_name(v)).read_bytes().split(b"\n")[0])
        sha = seal_entry(path, v, json.dumps({**doc, "parent": sha}).encode())
        v += 1


def read_everything(path: Path) -> None:
    """Every public reader on ``path``: each returns or raises StoreError or InputError."""
    readers = [store.read_summary, store.read_all_points, store.read_point_origins,
               lambda p: [store.read_records(p, kind) for kind in RECORD_KINDS]]
    try:
        ids = [r.run_id for r in store.read_summary(path).runs]
    except READ_ERRORS:
        ids = [1, 2]
    readers += [lambda p: [store.read_run(p, i) for i in ids], lambda p: store.read_run(p, 0)]
    for read in readers:
        try:
            read(path)
        except READ_ERRORS:
            pass


@pytest.mark.slow
@FUZZ
@given(data=st.data(), version=st.sampled_from([1, 2]), how=st.sampled_from(["mutated", "mutated", "mutated", "bytes", "JSON"]),
       op=st.sampled_from(["replace", "replace", "delete", "add"]), value=json_values)
def test_readers_and_check_on_garbage_entry_bodies(work: Path, data, version: int, how: str, op: str, value):
    """A log entry whose body is garbage but whose checksum and chain are valid: every reader returns or raises
    StoreError/InputError, `check_store` reports (or refuses in one line), `dwl check` prints no traceback."""
    path = store_copy(work)
    doc = json.loads((path / entry_name(version)).read_bytes().split(b"\n")[0])
    if how == "bytes":
        body = data.draw(st.binary(max_size=300)).replace(b"\n", b" ")
    elif how == "JSON":
        body = json.dumps(value).encode()
    else:
        body = json.dumps(mutated(doc, data.draw(st.sampled_from(paths_of(doc))), op, value)).encode()
    rechain(path, version, seal_entry(path, version, body))
    read_everything(path)
    try:
        report = check_store(path)
        assert isinstance(report.problems, tuple)
    except StoreError:
        pass
    r = dwl("check", "--store", path)
    assert r.exception is None or isinstance(r.exception, SystemExit), repr(r.exception)
    assert r.exit_code in (0, 1, 2) and "Traceback" not in r.stderr and "internal error" not in r.stderr, r.stderr
    assert r.exit_code == 0 or len(r.stderr.strip().splitlines()) == 1
    shutil.rmtree(path)


# ---------------------------------------------------------------- flipped bytes
@pytest.fixture(scope="module")
def tiny(work: Path) -> Path:
    """``base``, then cheap commits (a record each) up to version 65: 65 log entries, a checkpoint (64), 2 data files."""
    path = work / "tiny"
    shutil.copytree(work / "base", path)
    for i in range(store.read_summary(path).version + 1, CHECKPOINT_EVERY + 2):
        store.transaction(path, lambda tx, i=i: tx.put_record("evaluation", {"commit": i}))
    assert (path / entry_name(CHECKPOINT_EVERY, checkpoint=True)).is_file()
    assert check_store(path).ok
    return path


def flat(x):
    """``x`` (a reader's result) as nested tuples of exact values: arrays by dtype, shape and bytes."""
    if isinstance(x, np.ndarray):
        return ("array", x.dtype.str, x.shape, x.tobytes())
    if dataclasses.is_dataclass(x):
        return (type(x).__name__, tuple((f.name, flat(getattr(x, f.name))) for f in dataclasses.fields(x)))
    if isinstance(x, dict):
        return ("dict", tuple((k, flat(v)) for k, v in x.items()))
    if isinstance(x, (list, tuple)):
        return (type(x).__name__, tuple(flat(v) for v in x))
    return repr(x)


def content(path: Path):
    """Everything the public readers give of the store at ``path``: summary, every run's trace, points, origins, records."""
    with store.snapshot(path) as s:
        summary = s.summary()
        return flat((dataclasses.replace(summary, path=Path("store")), [s.run(r.run_id) for r in summary.runs],
                     s.all_points(), s.point_origins(), [s.records(k) for k in RECORD_KINDS]))


def store_files(path: Path) -> dict[str, list[str]]:
    names = [str(p.relative_to(path)) for p in sorted(path.rglob("*")) if p.is_file()]
    return {"log entry": [n for n in names if n.startswith("log/") and "checkpoint" not in n],
            "checkpoint": [n for n in names if "checkpoint" in n],
            "data file": [n for n in names if n.startswith("data/")]}


def flipped(src: Path, dst: Path, name: str, at: int, xor: int) -> Path:
    shutil.copytree(src, dst)
    b = bytearray((dst / name).read_bytes())
    b[at] ^= xor
    (dst / name).write_bytes(bytes(b))
    return dst


FLIPS = 200


@pytest.mark.slow
def test_no_flipped_byte_passes_as_sound_with_changed_data(tiny: Path, tmp_path: Path, capsys):
    """Issue 27, item 3: 200 single-byte flips (seeded), each in a copy of the store: in a log entry, the checkpoint
    or a data file (a kind chosen evenly, then a file, a byte and a nonzero XOR).  `check_store` reports a problem,
    or everything the readers give is byte-identical to the original's; never sound with changed data."""
    original, files = content(tiny), store_files(tiny)
    kinds = list(files)
    rng = np.random.default_rng(27)
    counts = dict.fromkeys(["flipped", "detected", "unchanged and sound", "passed with changed data"], 0)
    by_kind = dict.fromkeys(kinds, 0)
    passed = []
    for i in range(FLIPS):
        kind = kinds[int(rng.integers(len(kinds)))]
        name = files[kind][int(rng.integers(len(files[kind])))]
        at, xor = int(rng.integers((tiny / name).stat().st_size)), int(rng.integers(1, 256))
        path = flipped(tiny, tmp_path / f"flip-{i}", name, at, xor)
        counts["flipped"] += 1
        by_kind[kind] += 1
        try:
            detected = not check_store(path).ok
        except StoreError:
            detected = True
        if detected:
            counts["detected"] += 1
        else:
            try:
                same = content(path) == original
            except READ_ERRORS:
                same = False
            counts["unchanged and sound" if same else "passed with changed data"] += 1
            if not same:
                passed.append((name, at, xor))
        shutil.rmtree(path)
    with capsys.disabled():
        print(f"\nbyte flips: {counts}; flipped by kind of file: {by_kind}")
    assert counts["flipped"] == FLIPS and counts["passed with changed data"] == 0, passed


def _targets(tiny: Path) -> dict[str, str]:
    files = store_files(tiny)
    return {"first entry": entry_name(1), "middle entry": entry_name(33), "last entry": files["log entry"][-1],
            "checkpoint": files["checkpoint"][0], **{f"data file {i + 1}": n for i, n in enumerate(files["data file"])}}


def _env() -> dict:
    return {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, (str(ROOT), os.environ.get("PYTHONPATH"))))}


TRANSACTION = """
import sys
from dwl_cli import store
from dwl_cli.errors import DwlError
for p in sys.argv[1:]:
    try:
        store.transaction(p, lambda tx: tx.put_record("evaluation", {"x": 1}))
        print("committed")
    except DwlError as e:
        print(type(e).__name__, e.exit_code, str(e).replace("\\n", " "))
"""


@pytest.mark.slow
def test_writers_refuse_a_store_with_a_flipped_byte(tiny: Path, tmp_path: Path):
    """Issue 27, item 3: one flipped byte in any log entry, the checkpoint or any data file, and `dwl practice`
    (each in a fresh process) refuses in one line (exit 2) and `store.transaction` with a record raises a
    StoreError; neither writes anything."""
    targets = _targets(tiny)
    paths = {what: flipped(tiny, tmp_path / what.replace(" ", "-"), name, (tiny / name).stat().st_size // 2, 0x01)
             for what, name in targets.items()}
    before = {what: tree(p) for what, p in paths.items()}
    for what, path in paths.items():
        assert not check_store(path).ok, what
        r = subprocess.run([sys.executable, "-m", "dwl_cli", "practice", "--store", str(path), "--runs", "1", "-q"],
                           env=_env(), capture_output=True, text=True, timeout=300)
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 2 and len(lines) == 1 and lines[0].startswith("dwl: error: "), (what, r.returncode, r.stderr)
        assert str(path) in lines[0] and "damaged dwl store" in lines[0], (what, lines)
        assert tree(path) == before[what], what
    r = subprocess.run([sys.executable, "-c", TRANSACTION, *map(str, paths.values())], env=_env(),
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    for (what, path), line in zip(paths.items(), r.stdout.splitlines(), strict=True):
        assert line.startswith("StoreError 2 ") and "damaged dwl store" in line, (what, line)
        assert tree(path) == before[what], what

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
    before = tree(path)
    refused(dwl(args[0], "--store", path, *args[1:]), "expected")
    assert tree(path) == before


def test_reproduce_refuses_counts_past_its_bound(tmp_path: Path):
    for option in ("--seeds", "--practice-runs", "--evaluate-runs", "--relearn-runs", "--relearn-repeats"):
        refused(dwl("reproduce", "--out", tmp_path / "r", option, 10**7), option, "expected at most 10000")
    assert not (tmp_path / "r").exists()
