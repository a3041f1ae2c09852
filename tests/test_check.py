"""`dwl check` (dwl_cli.app.check): a sound store passes; each kind of damage is found, named and exits 1.

The semantic damage is made with valid checksums: a log entry is rewritten and re-sealed (its JSON line and
the SHA-256 of that line, :func:`dwl_cli.store.catalog.seal`), the entries after it re-chained to it, and a
data file is replaced by another valid HDF5 file whose SHA-256 and size the re-sealed catalog lists, so that
only the checks of what the values mean can find it.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from collections.abc import Callable
from pathlib import Path

import h5py
import numpy as np
import pytest
from helpers import SHORT_TRACK, copy_store, dwl, refused

from dwl_cli import store
from dwl_cli.app import check
from dwl_cli.store.catalog import seal

# ---------------------------------------------------------------- tampering with valid checksums
def entry_path(path: Path, version: int) -> Path:
    return path / "log" / f"{version:020d}.json"


def last_version(path: Path) -> int:
    return max(int(p.name.split(".")[0]) for p in (path / "log").glob("*.json") if ".checkpoint" not in p.name)


def read_entry(path: Path, version: int) -> dict:
    return json.loads(entry_path(path, version).read_bytes().split(b"\n")[0])


def write_entry(path: Path, version: int, body: dict) -> str:
    """Write entry ``version`` as ``body``, sealed; return the SHA-256 of its line."""
    line = json.dumps(body, separators=(",", ":")).encode()
    entry_path(path, version).write_bytes(seal(line))
    return hashlib.sha256(line).hexdigest()


def edit_entry(path: Path, version: int, edit: Callable[[dict], None]) -> None:
    """Apply ``edit`` to the body of entry ``version``, re-seal it and re-chain the entries after it."""
    assert not [p for p in (path / "log").glob("*.checkpoint.json") if int(p.name.split(".")[0]) >= version]
    body = read_entry(path, version)
    edit(body)
    sha = write_entry(path, version, body)
    for v in range(version + 1, last_version(path) + 1):
        body = read_entry(path, v)
        body["parent"] = sha
        sha = write_entry(path, v, body)


def datasets(file: Path) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    with h5py.File(file, "r") as f:
        f.visititems(lambda k, o: out.__setitem__(k, o[()]) if isinstance(o, h5py.Dataset) else None)
    return out


def replace_data(path: Path, name: str, edit: Callable[[dict[str, np.ndarray]], None]) -> None:
    """Replace data file ``name`` by a valid HDF5 file (fletcher32 on each dataset) of its datasets after
    ``edit``, and list its SHA-256 and size in the (re-sealed) entry that lists the file."""
    arrays = datasets(path / name)
    edit(arrays)
    (path / name).unlink()
    with h5py.File(path / name, "w") as f:
        for k, a in arrays.items():
            f.create_dataset(k, data=a, fletcher32=True)
    row = {"sha256": hashlib.sha256((path / name).read_bytes()).hexdigest(), "size": (path / name).stat().st_size}
    version = next(v for v in range(1, last_version(path) + 1) if name in read_entry(path, v)["files"])
    edit_entry(path, version, lambda e: e["files"][name].update(row))


def run_file(path: Path, run_id: int) -> str:
    with store.snapshot(path) as s:
        return s.state.runs[run_id - 1].file


def points_files(path: Path, source: str) -> list[str]:
    with store.snapshot(path) as s:
        return [p.file for p in s.state.points if p.source == source]


def tree(path: Path) -> dict[str, bytes]:
    """Every file under ``path`` (relative name -> bytes)."""
    return {str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file()}


# ---------------------------------------------------------------- the stores
@pytest.fixture(scope="module")
def sound(tmp_path_factory) -> Path:
    """On a short track: a demonstration (run 1), a practice run without advice (2), advised, two practice runs
    with the baseline update (3, 4; scripted advice), an evaluation and relearned weights (not saved)."""
    d = tmp_path_factory.mktemp("c")
    (d / "short.toml").write_text(SHORT_TRACK)
    path = d / "store"
    for args in (["demonstrate", "--track", d / "short.toml", "--seed", 5],
                 ["practice", "--runs", 1, "--advisor", "none", "--seed", 5],
                 ["advise", "--run", 2, "--advisor", "scripted"],
                 ["practice", "--runs", 2, "--seed", 5, "--update", "baseline"],
                 ["evaluate", "--runs", 1], ["relearn-weights", "--runs", 1, "--repeats", 1]):
        r = dwl(args[0], "--store", path, *args[1:], "-q")
        assert r.exit_code == 0, (args, r.stdout, r.stderr)
    return path


@pytest.fixture
def copy(sound: Path, tmp_path: Path) -> Path:
    return copy_store(sound, tmp_path)


def problems_of(r) -> list[str]:
    return [line.removeprefix("problem: ") for line in r.stdout.splitlines() if line.startswith("problem: ")]


def found(path: Path, *words: str) -> list[str]:
    """Run `dwl check`: it must exit 1 with one error line, list a problem holding all ``words``, and write nothing."""
    before = tree(path)
    r = dwl("check", "--store", path)
    assert r.exit_code == 1, r.stdout + r.stderr
    problems = problems_of(r)
    assert any(all(w in line for w in words) for line in problems), (words, problems)
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("dwl: error: ") and f"{len(problems)} problem(s) found" in err[0], err
    assert "ok: the store is sound" not in r.stdout
    assert tree(path) == before  # check never writes
    return problems


# ---------------------------------------------------------------- a sound store
def test_sound_store_passes(sound: Path):
    before = tree(sound)
    r = dwl("check", "--store", sound, "--json")
    assert r.exit_code == 0, r.stdout + r.stderr
    d = json.loads(r.stdout)
    s = store.read_summary(sound)
    assert d["ok"] and d["problems"] == [] and d["garbage"] == d["removed"] == 0
    assert (d["runs"], d["sources"], d["points"]) == (4, 3, sum(x.n_points for x in s.sources))
    assert d["records"] == 4 + 1 + 1  # feedback on run 2 (none, then scripted), 3, 4; an evaluation; relearned weights
    assert d["updates_checked"] == 3  # runs 2, 3 and 4 recomputed
    assert d["version"] == s.version == last_version(sound)
    assert d["schema_version"] == store.SCHEMA_VERSION and d["dwl_version"] == d["written_by"] == "0.1.0"
    r = dwl("check", "--store", sound)
    assert r.exit_code == 0 and r.stdout.strip().endswith("ok: the store is sound") and r.stderr == ""
    assert f"version {s.version}" in r.stdout and "4 runs" in r.stdout and "3 weight updates recomputed" in r.stdout
    assert tree(sound) == before


def test_every_array_and_entry_carries_its_checksum(sound: Path):
    """Issue 27, item 3: each dataset has HDF5's fletcher32 filter; the catalog lists each data file's SHA-256
    and size; each log entry ends in its own SHA-256 and names its parent's."""
    listed: dict[str, dict] = {}
    parent = None
    for v in range(1, last_version(sound) + 1):
        line, sha, end = entry_path(sound, v).read_bytes().split(b"\n")
        assert end == b"" and sha.decode() == hashlib.sha256(line).hexdigest()
        body = json.loads(line)
        assert body["version"] == v and body["parent"] == parent
        parent = sha.decode()
        listed |= body["files"]
    files = sorted(str(p.relative_to(sound)) for p in (sound / "data").iterdir())
    assert sorted(listed) == files
    for name in files:
        data = (sound / name).read_bytes()
        assert listed[name] == {"sha256": hashlib.sha256(data).hexdigest(), "size": len(data)}
        with h5py.File(sound / name, "r") as f:
            found_sets = []
            f.visititems(lambda k, o: found_sets.append(o) if isinstance(o, h5py.Dataset) else None)
            assert found_sets and all(d.fletcher32 for d in found_sets), name


def test_recomputed_update_is_what_practice_stored(sound: Path):
    previous = []
    for run in (x for x in store.read_summary(sound).runs if x.kind == "practice"):
        t = store.read_run(sound, run.run_id)
        np.testing.assert_array_equal(check.recomputed_log_weights(t, previous), t.log_weights_after)
        previous.append(run.history_entry())


# ---------------------------------------------------------------- what the values mean (valid checksums)
def _run_field(version: int, **values):
    return lambda p: edit_entry(p, version, lambda e: e["runs"][0].update(values))


def _weight(version: int, source: str, delta: float):
    return lambda p: edit_entry(p, version, lambda e: e["log_weights"].__setitem__(source, e["log_weights"][source] + delta))


def _feedback_run(run):
    """The first feedback record (on run 2, by the advisor "none") made to name ``run``."""
    def edit(p: Path) -> None:
        v = next(v for v in range(1, last_version(p) + 1) if any(k == "feedback" for k, _ in read_entry(p, v)["records"]))
        edit_entry(p, v, lambda e: e["records"][0][1].__setitem__("run", run))
    return edit


def _run_array(run_id: int, name: str, fn):
    def edit(p: Path) -> None:
        key = f"runs/{run_id:06d}/{name}"
        replace_data(p, run_file(p, run_id), lambda a: a.__setitem__(key, fn(a[key])))
    return edit


def _p_away_from_chosen(run_id: int):
    """Run ``run_id``'s p made one-hot on a source other than the one each step chose (rows still sum to 1)."""
    def edit(p: Path) -> None:
        g = f"runs/{run_id:06d}"

        def move(a: dict) -> None:
            probs, chosen = a[f"{g}/p"], a[f"{g}/chosen"].astype(np.int64)
            a[f"{g}/p"] = np.eye(probs.shape[1])[(chosen + 1) % probs.shape[1]]
        replace_data(p, run_file(p, run_id), move)
    return edit


def _points(source: str, name: str, fn):
    """Array ``name`` of ``source``'s points in the first data file holding them, replaced by ``fn`` of it."""
    def edit(p: Path) -> None:
        key = f"points/{source}/{name}"
        replace_data(p, points_files(p, source)[0], lambda a: a.__setitem__(key, fn(a[key])))
    return edit


def _set_first(value):
    def fn(a: np.ndarray) -> np.ndarray:
        a = a.copy()
        a.flat[0] = value
        return a
    return fn


@pytest.mark.parametrize(
    ("edit", "words"),
    [
        (_run_field(1, reward=0.123), ["run 1", "reward is 0.123, but the trace gives"]),
        (_run_field(1, distance=9.0), ["run 1", "distance is 9.0, but the trace gives"]),
        (_run_field(1, run_index=7), ["run 1", "run_index is 7, expected its run id 1"]),
        (_run_field(1, track="chicane"), ["run 1", "recorded on track 'chicane', but the store's track is 'short'"]),
        (_weight(5, "T", 0.5), ["source 'T'", "log_weight is", "the weight after the last practice run (4)"]),
        (_run_array(3, "log_weights_after", lambda a: a + 0.01), ["run 3", "log_weights_after[T] is",
                                                                  "but the baseline update of the stored trace gives"]),
        (_run_array(3, "log_weights_before", lambda a: a - 0.01), ["run 3", "log_weights_after[", "update of the stored trace"]),
        (_run_array(2, "p", lambda a: a * 0.9), ["run 2", "p: expected rows of probabilities in [0, 1] summing to 1"]),
        (_p_away_from_chosen(4), ["run 4", "chosen: a draw chose a source its p gave no probability"]),
        (_run_array(2, "pose", lambda a: a + np.array([0.0, 30.0, 0.0])),
         ["run 2", "pose(s) lie outside the store's track 'short'", "not driven on this track"]),
        (_points("T", "origin_step", lambda a: np.where(a > 0, a - 1, a)),
         ["source 'T'", "obs: points taken from run 1 differ from that run's observations at their steps"]),
        (_points("T", "origin_run", lambda a: np.full_like(a, 9)), ["source 'T'", "origin_run names runs [9] that are not stored"]),
        (_points("T", "origin_step", lambda a: a + 10_000), ["source 'T'", "origin_step: step", "is past the end of run 1"]),
        (_points("C", "act", lambda a: a[::-1].copy()), ["source 'C'", "act: points taken from run", "differ from that run's actions"]),
        (_points("A", "obs", _set_first(1e3)), ["source 'A'", "obs: values outside the policy's observation bounds"]),
        (_points("A", "act", lambda a: a * 0 + 50.0), ["source 'A'", "act: values outside the robot's action bounds"]),
        (_feedback_run(1), ["record feedback 1", "run 1 is not a stored practice run"]),
        (_feedback_run(99), ["record feedback 1", "run 99 is not a stored practice run"]),
        (_feedback_run(True), ["record feedback 1", "run True is not a stored practice run"]),
        (_feedback_run([2]), ["record feedback 1", "run [2] is not a stored practice run"]),
        (lambda p: edit_entry(p, 4, lambda e: e["runs"][0]["extra"].update(gamma=None)),
         ["run 3", "extra: the recorded update cannot be recomputed"]),
        (lambda p: edit_entry(p, 4, lambda e: e["runs"][0]["extra"].update(rule=["paper"])),
         ["run 3", "extra: expected the update rule"]),
        (lambda p: edit_entry(p, 1, lambda e: e["settings"]["policy"].__setitem__("bandwidth", -1.0)), ["settings", "policy settings"]),
    ],
)
@pytest.mark.slow
def test_semantic_damage_with_valid_checksums_is_found(copy: Path, edit, words):
    edit(copy)
    assert store.verify(copy).problems == ()  # every checksum and the chain are valid: only the meaning is wrong
    found(copy, *words)


def test_a_run_driven_on_another_track_is_found_by_its_poses(copy: Path):
    """A run committed through the public writer but driven on another track (as a lost create race once wrote)."""
    from dwl_cli.core.models import RobotConfig
    from dwl_cli.core.teachers import demonstrate_scripted
    from dwl_cli.core.track import Track
    from dwl_cli.core.types import RunTrace
    from dwl_cli.files.loaders import load_profile, load_track

    ep = demonstrate_scripted(load_profile("expert"), Track(load_track("chicane")), RobotConfig(), 0, [0])[0].episode
    run_id = store.transaction(copy, lambda tx: tx.add_run(RunTrace(
        kind="evaluation", episode=ep, seed=0, run_index=0, track="chicane", driver="scripted:expert")))
    found(copy, f"run {run_id}", "recorded on track 'chicane', but the store's track is 'short'")
    found(copy, f"run {run_id}", "outside the store's track 'short'", "not driven on this track")


def test_poses_are_judged_by_where_they_lie_not_by_the_progress_recorded(copy: Path):
    """A run whose progress was rewritten (pointing far along the track) but whose poses lie on it has a
    metric problem and no pose problem."""
    _run_array(1, "progress", lambda a: np.full_like(a, 2.5))(copy)
    problems = found(copy, "run 1", "distance is")
    assert not [x for x in problems if "outside the store's track" in x], problems


# ---------------------------------------------------------------- checksums, the chain, the data files
def _flip(rel: str, at: int = 40):
    def edit(p: Path) -> None:
        f = p / rel
        b = bytearray(f.read_bytes())
        b[at] ^= 0x20
        f.write_bytes(bytes(b))
    return edit


def test_a_flipped_entry_byte_fails_its_checksum(copy: Path):
    _flip("log/00000000000000000003.json")(copy)
    found(copy, "log/00000000000000000003.json fails its checksum")


def test_a_resealed_entry_that_is_not_rechained_breaks_the_chain(copy: Path):
    body = read_entry(copy, 3)
    body["time"] = "2000-01-01T00:00:00+00:00"
    write_entry(copy, 3, body)
    found(copy, "log/00000000000000000004.json", "its parent is not the entry before it")


def test_a_missing_entry_is_found(copy: Path):
    entry_path(copy, 3).unlink()
    found(copy, "the log has no entry for version 3")


def test_an_entry_that_fails_the_schema_is_found(copy: Path):
    edit_entry(copy, last_version(copy), lambda e: e.__setitem__("bogus", 1))
    found(copy, f"log/{last_version(copy):020d}.json", "bogus")


def test_a_data_file_with_the_right_sha_but_wrong_shapes_is_found(copy: Path):
    name, key = run_file(copy, 1), "runs/000001/obs"
    k = store.read_summary(copy).runs[0].steps
    replace_data(copy, name, lambda a: a.__setitem__(key, a[key][:-1]))
    found(copy, name, f"{key} is <f8 ({k - 1}, 5), expected f8 ({k}, 5)")
    replace_data(copy, name, lambda a: a.__setitem__(key, np.zeros((k, 5), np.float32)))
    found(copy, name, f"{key} is <f4 ({k}, 5), expected f8 ({k}, 5)")
    replace_data(copy, name, lambda a: a.pop(key))
    found(copy, name, f"has no dataset {key}")


def test_a_changed_data_file_fails_its_checksum(copy: Path):
    name = run_file(copy, 2)
    _flip(name, 5000)(copy)
    found(copy, f"{name} fails its checksum")
    (copy / name).write_bytes((copy / name).read_bytes()[:-1])
    found(copy, f"{name} has", "bytes, the catalog says")


def test_a_missing_data_file_is_found(copy: Path):
    name = run_file(copy, 4)
    (copy / name).unlink()
    found(copy, f"{name} is missing")


def test_a_checkpoint_is_checked_against_the_log(copy: Path):
    """A checkpoint (every 64 versions) that fails its checksum is a problem, and the store still reads (the log
    gives the same state); one re-sealed with another catalog is a problem too."""
    for i in range(last_version(copy), 64):
        store.transaction(copy, lambda tx, i=i: tx.put_record("evaluation", {"commit": i}))
    cp = copy / "log" / f"{64:020d}.checkpoint.json"
    assert cp.is_file() and dwl("check", "--store", copy).exit_code == 0
    summary, sound_cp = store.read_summary(copy), cp.read_bytes()
    _flip(str(cp.relative_to(copy)), 100)(copy)
    found(copy, f"{cp.relative_to(copy)} fails its checksum")
    assert store.read_summary(copy) == summary
    body = json.loads(sound_cp.split(b"\n")[0])
    body["records"] = body["records"][:-1]
    cp.write_bytes(seal(json.dumps(body).encode()))
    found(copy, f"{cp.relative_to(copy)}: does not hold the catalog of version 64")


# ---------------------------------------------------------------- garbage and --repair
def test_garbage_is_counted_and_repaired(copy: Path):
    """Files no version uses (a killed writer's): counted, not a problem; `--repair` removes those older than an
    hour, `store.repair(..., age=0)` all of them; the store stays sound and unchanged otherwise."""
    sound_tree = tree(copy)
    junk = [copy / "tmp" / "0123456789abcdef0123456789abcdef.h5", copy / "data" / ("f" * 32 + ".h5"),
            copy / "log" / ".tmp-0123"]
    for p in junk:
        p.write_bytes(b"left by a killed writer")
    r = dwl("check", "--store", copy, "--json")
    assert r.exit_code == 0, r.stdout
    d = json.loads(r.stdout)
    assert d["ok"] and d["garbage"] == 3 and d["removed"] == 0
    r = dwl("check", "--store", copy)
    assert r.exit_code == 0 and "3 files no version uses (`dwl check --repair` removes them)" in r.stdout
    r = dwl("check", "--store", copy, "--repair", "--json")  # all younger than an hour: kept
    assert r.exit_code == 0 and json.loads(r.stdout)["removed"] == 0 and all(p.exists() for p in junk)
    old = time.time() - 2 * 3600
    os.utime(junk[0], (old, old))
    r = dwl("check", "--store", copy, "--repair")
    assert r.exit_code == 0 and "1 files of killed writers removed" in r.stdout and "2 files no version uses" in r.stdout
    assert not junk[0].exists()
    integrity = store.verify(copy)
    assert integrity.problems == () and sorted(integrity.garbage) == sorted(junk[1:])
    assert sorted(store.repair(copy, integrity.garbage, age=0)) == sorted(junk[1:])
    assert tree(copy) == sound_tree
    assert json.loads(dwl("check", "--store", copy, "--json").stdout)["garbage"] == 0


def test_json_lists_the_problems_and_exits_1(copy: Path):
    _feedback_run(1)(copy)
    _weight(5, "T", 0.5)(copy)
    r = dwl("check", "--store", copy, "--json")
    assert r.exit_code == 1
    d = json.loads(r.stdout)
    assert not d["ok"] and len(d["problems"]) == 2 and d["runs"] == 4 and d["path"] == str(copy)
    assert any(x.startswith("record feedback 1: ") for x in d["problems"])
    assert any(x.startswith("source 'T': log_weight is") for x in d["problems"])
    assert "2 problem(s) found" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_what_is_not_a_store_is_refused_with_exit_2(tmp_path: Path):
    refused(dwl("check", "--store", tmp_path / "none"), "no such store")
    (tmp_path / "x.h5").write_bytes(b"hello")
    refused(dwl("check", "--store", tmp_path / "x.h5"), "not a dwl store")
    with h5py.File(tmp_path / "old.h5", "w") as f:
        f.attrs["format"] = "dwl-store"
    refused(dwl("check", "--store", tmp_path / "old.h5"), "single-file store of an older dwl")
    (tmp_path / "empty").mkdir()
    refused(dwl("check", "--store", tmp_path / "empty"), "not a dwl store")
    (tmp_path / "empty" / "log").mkdir()
    refused(dwl("check", "--store", tmp_path / "empty"), "not a dwl store", "no entries")
    refused(dwl("check", "--store", tmp_path / "none", "--json"), "no such store")


@pytest.mark.slow
def test_a_draw_from_the_exploration_mixture_is_sound_where_p_gives_the_source_nothing(tmp_path: Path):
    """With gamma > 0 a draw is from q = (1 - gamma) p + gamma / m': a huge eta drives p of every source but the
    best to exactly 0, and exploration still draws them (the run is as practice made it, so check calls it sound)."""
    path = tmp_path / "store"
    assert dwl("demonstrate", "--store", path, "-q").exit_code == 0  # the paper track
    r = dwl("practice", "--store", path, "--runs", 3, "--update", "softmax-mean", "--eta", "1e308", "--select", "run",
            "--gamma", "0.3", "-q")
    assert r.exit_code == 0, r.stderr
    runs = [store.read_run(path, i) for i in range(2, 5)]
    assert any((t.p[np.arange(len(t.chosen)), t.chosen] == 0).any() for t in runs)  # a draw p gave nothing
    r = dwl("check", "--store", path)
    assert r.exit_code == 0, r.stdout
