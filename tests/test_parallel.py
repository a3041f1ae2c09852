"""--workers, --scheduler, --shard and `dwl merge`: the same numbers on every executor and split.

Every parallel or sharded result is compared with ``==`` to the serial one (the
store records, the JSON lines printed, reproduce's summary.json and report.md),
never with a tolerance.  Dask runs on a LocalCluster bound to 127.0.0.1 only.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import shutil
import socket
from pathlib import Path

import helpers
import pytest
from helpers import refused, store_bytes

from dwl_cli import store
from dwl_cli.app import parallel
from dwl_cli.errors import InputError
from dwl_cli.files import shards

NO_SLURM = {"SLURM_ARRAY_TASK_ID": None, "SLURM_ARRAY_TASK_COUNT": None}
EVAL = ["evaluate", "--conditions", "paper", "--runs", "4", "--json"]
RELEARN = ["relearn-weights", "--runs", "2", "--repeats", "3", "--json", "--quiet"]
SMALL = ["--seeds", "2", "--practice-runs", "1", "--evaluate-runs", "2", "--relearn-runs", "1", "--relearn-repeats", "2",
         "--quiet"]


def dwl(*args, env: dict | None = None):
    return helpers.dwl(*args, env={**NO_SLURM, **(env or {})})


def ok(r) -> str:
    assert r.exit_code == 0, (r.exit_code, r.stderr, r.exception)
    return r.stdout


def copy(src: Path, d: Path, name: str = "store") -> Path:
    d.mkdir(parents=True, exist_ok=True)
    shutil.copytree(src, d / name)
    return d / name


# ---------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def base(practiced: Path) -> Path:
    """demonstrate --seed 0 and practice --runs 2 (conftest's session store): sources to evaluate. Never modified."""
    return practiced


@pytest.fixture(scope="module")
def serial(base: Path, tmp_path_factory) -> dict:
    """The serial evaluation and relearning: what every other executor must equal."""
    path = copy(base, tmp_path_factory.mktemp("serial"))
    ev, rl = ok(dwl(*EVAL, "--store", path)), ok(dwl(*RELEARN, "--store", path))
    return {"eval_out": ev, "relearn_out": rl, "evaluation": store.read_records(path, "evaluation"),
            "relearn": store.read_records(path, "relearn")}


def local_cluster(processes: bool, n_workers: int = 1):
    """``n_workers`` workers with one thread each; the scheduler, workers and their HTTP servers on 127.0.0.1 only."""
    distributed = pytest.importorskip("distributed")
    loopback = "127.0.0.1:0"  # a free port on the loopback interface (None would still bind port 8787)
    return distributed.LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=processes, protocol="tcp",
                                    host="127.0.0.1", dashboard_address=loopback, worker_dashboard_address=loopback)


@pytest.fixture(scope="module")
def cluster():
    with local_cluster(processes=False) as c:
        assert c.scheduler_address.startswith("tcp://127.0.0.1:")
        yield c.scheduler_address
        parallel.close_sessions()


def _records(path: Path, kind: str) -> list[dict]:
    """The records of ``kind`` but for the ``shards`` digests a merged one keeps."""
    return [{k: v for k, v in r.items() if k != "shards"} for r in store.read_records(path, kind)]


def _same_as_serial(path: Path, serial: dict, ev: str | None, rl: str | None) -> None:
    if ev is not None:
        assert ev == serial["eval_out"]
        assert _records(path, "evaluation") == serial["evaluation"]
    if rl is not None:  # without the evaluation before it, the relearn record is number 1, not 2
        assert rl == (serial["relearn_out"] if ev is not None else serial["relearn_out"].replace('"record": 2', '"record": 1'))
        assert _records(path, "relearn") == serial["relearn"]


# ---------------------------------------------------------------- the helpers
def test_split_is_contiguous_and_even():
    assert parallel.split(range(10), 3) == [[0, 1, 2, 3], [4, 5, 6], [7, 8, 9]]
    assert parallel.split([5, 6], 4) == [[5], [6]]
    assert parallel.split([1, 2, 3], 1) == [[1, 2, 3]]
    assert parallel.split([], 3) == []


def test_split_by_weight_is_contiguous_and_balanced():
    assert parallel.split(range(6), 2, [1, 1, 1, 1, 1, 5]) == [[0, 1, 2, 3, 4], [5]]
    assert parallel.split(range(6), 2, [5, 1, 1, 1, 1, 1]) == [[0], [1, 2, 3, 4, 5]]
    assert parallel.split(range(4), 3, [1, 1, 1, 1]) == [[0], [1, 2], [3]]
    assert parallel.split(range(3), 5, [1, 1, 1]) == [[0], [1], [2]]
    assert parallel.split([7], 2, [3.0]) == [[7]]
    for n in (1, 2, 3, 7):  # every item once, in order, whatever the weights
        chunks = parallel.split(range(20), n, [(i * 7) % 5 + 0.5 for i in range(20)])
        assert [i for c in chunks for i in c] == list(range(20)) and all(chunks)


def test_cpu_meter_counts_other_programs_only(monkeypatch):
    """Busy time on the machine less this process's and its helpers': another program's core is seen, one's own
    work is not; without /proc/stat it cannot tell and says spare."""
    monkeypatch.setattr(parallel.os, "cpu_count", lambda: 2)
    samples = iter([(100.0, 10.0, 0.0), (103.0, 11.0, 2.0), (103.0, 11.0, 2.0), (103.0, 11.0, 2.0)])
    meter = parallel.CpuMeter(lambda: next(samples))  # (machine busy s, own CPU s, clock s)
    assert meter.others(helpers_cpu=1.0) == pytest.approx(0.5)  # (3 busy - 1 own - 1 helper) / 2 s
    assert meter.spare(2, helpers_cpu=1.0)  # others used 0.5 core: 2 cores for 2 processes, just
    assert not meter.spare(2, helpers_cpu=0.0)  # others used 1 core: none for a second process
    blind = parallel.CpuMeter(lambda: (None, 1.0, 1.0))
    assert blind.others() is None and blind.spare(2)
    real = parallel.CpuMeter()  # the real one reads /proc/stat: it measures where that file is
    sum(range(10**5))
    assert (real.others() is None) == (not Path("/proc/stat").is_file())


def _slow_sum(chunk):
    return sum(chunk)


@pytest.mark.slow
def test_helpers_share_work_when_it_pays_and_else_do_none(monkeypatch):
    """Helpers started ahead: one chunk here and one on each helper when they are ready and a core is spare
    (forced here); all of it here when not (the same results either way)."""
    with parallel.Helpers(1) as h:
        while not h.ready():
            pass
        monkeypatch.setattr(parallel, "SPARE", 99.0)  # whatever else runs on the machine
        assert h.pays()
        assert parallel.run_chunks(_slow_sum, range(10), workers=2, helpers=h) == [10, 35]
        assert parallel.run_chunks(_slow_sum, range(6), workers=2, helpers=h, weights=[1, 1, 1, 1, 1, 5]) == [10, 5]
        monkeypatch.setattr(parallel, "SPARE", -99.0)  # no core to spare
        assert not h.pays()
        assert parallel.run_chunks(_slow_sum, range(10), workers=2, helpers=h) == [45]


def test_run_chunks_serial_processes_and_refusals():
    assert parallel.run_chunks(sum, range(10)) == [45]
    assert parallel.run_chunks(sum, range(10), workers=2) == [10, 35]  # two spawned processes
    assert parallel.run_chunks(sum, [], workers=2) == []
    for bad in (0, -1):
        with pytest.raises(InputError, match="--workers: expected a whole number of processes, at least 1"):
            parallel.run_chunks(sum, [1], workers=bad)


@pytest.mark.parametrize("text", ["3/2", "x", "0/0", "2/2", "-1/2", "1", "1/2/3", "a/b", ""])
def test_parse_shard_refuses(text: str):
    with pytest.raises(InputError, match=r"--shard: expected I/N with 0 <= I < N"):
        shards.parse(text)


def test_shard_take_and_resolve():
    s = shards.parse("1/3")
    assert (s.index, s.count, s.tag) == (1, 3, "shard-1-of-3")
    assert s.take(range(7), "runs") == [1, 4]
    with pytest.raises(InputError, match="--shard 1/3: 3 shards for 2 runs"):
        s.take(range(2), "runs")
    env = {"SLURM_ARRAY_TASK_ID": "2", "SLURM_ARRAY_TASK_COUNT": "4"}
    assert shards.resolve(None, {}) is None
    assert shards.resolve(None, env) == shards.Shard(2, 4)
    assert shards.resolve("0/2", env) == shards.Shard(0, 2)  # --shard wins
    assert shards.resolve("none", env) is None
    assert shards.resolve(None, {**env, "SLURM_ARRAY_TASK_ID": "3", "SLURM_ARRAY_TASK_MIN": "1"}) == shards.Shard(2, 4)
    assert shards.resolve(None, {"SLURM_ARRAY_TASK_ID": "4", "SLURM_ARRAY_TASK_COUNT": "3", "SLURM_ARRAY_TASK_MIN": "0",
                                 "SLURM_ARRAY_TASK_STEP": "2"}) == shards.Shard(2, 3)
    with pytest.raises(InputError, match="SLURM_ARRAY_TASK_ID"):
        shards.resolve(None, {"SLURM_ARRAY_TASK_ID": "5", "SLURM_ARRAY_TASK_COUNT": "4"})
    with pytest.raises(InputError, match="SLURM_ARRAY_TASK_ID"):
        shards.resolve(None, {"SLURM_ARRAY_TASK_ID": "x", "SLURM_ARRAY_TASK_COUNT": "4"})


def test_fingerprint_follows_the_experiment(base: Path):
    s, points = store.read_summary(base), store.read_all_points(base)
    ident = shards.store_identity(s, points)
    assert ident == shards.store_identity(store.read_summary(base), store.read_all_points(base))
    params = {"seed": 0, "runs": 4}
    fp = shards.fingerprint("evaluation", ident, params)
    assert len(fp) == 64 and fp == shards.fingerprint("evaluation", ident, dict(params))
    assert fp != shards.fingerprint("relearn", ident, params)
    assert fp != shards.fingerprint("evaluation", ident, {**params, "seed": 1})
    assert fp != shards.fingerprint("evaluation", {**ident, "log_weights": {"T": 1.0}}, params)


def test_merge_relearn_of_interleaved_repeats_is_the_whole(base: Path):
    from dwl_cli.experiments.evaluation import RelearnJob, merge_relearn, relearn
    from dwl_cli.core.domain import RacetrackDomain
    from dwl_cli.core.track import Track

    s, points = store.read_summary(base), store.read_all_points(base)
    run = lambda reps: relearn(RelearnJob(s.policy, points, 3, reps), RacetrackDomain(Track(s.track), s.robot), runs=2)  # noqa: E731
    assert merge_relearn([run([1]), run([0, 2])]) == run([0, 1, 2])


# ---------------------------------------------------------------- --workers
@pytest.mark.slow
def test_workers_give_the_serial_numbers(base: Path, serial: dict, tmp_path: Path):
    path = copy(base, tmp_path)
    _same_as_serial(path, serial, ok(dwl(*EVAL, "--store", path, "--workers", "3")),
                    ok(dwl(*RELEARN, "--store", path, "--workers", "2")))


def test_scheduler_without_dask_says_what_to_install(base: Path, tmp_path: Path, monkeypatch):
    import sys

    for name in ("distributed", "distributed.comm"):
        monkeypatch.setitem(sys.modules, name, None)  # import fails as if not installed
    path = copy(base, tmp_path)
    for cmd in (EVAL, RELEARN):
        refused(dwl(*cmd, "--store", path, "--scheduler", "tcp://127.0.0.1:8786"), "--scheduler",
                "pip install '.[dask]' in a clone of dwl (the extra 'dask' of dwl-lfd)")
    refused(dwl("reproduce", "--out", tmp_path / "r", "--scheduler", "tcp://127.0.0.1:8786", *SMALL), "'.[dask]'")
    assert not (tmp_path / "r").exists()


# ---------------------------------------------------------------- --scheduler (Dask)
@pytest.mark.slow
def test_dask_scheduler_gives_the_serial_numbers(base: Path, serial: dict, cluster: str, tmp_path: Path):
    path = copy(base, tmp_path)
    _same_as_serial(path, serial, ok(dwl(*EVAL, "--store", path, "--scheduler", cluster)),
                    ok(dwl(*RELEARN, "--store", path, "--scheduler", cluster, "--workers", "3")))


@pytest.mark.slow
def test_dask_worker_processes_give_the_serial_numbers(base: Path, serial: dict, tmp_path: Path):
    with local_cluster(processes=True) as c:
        assert c.scheduler_address.startswith("tcp://127.0.0.1:")
        path = copy(base, tmp_path)
        _same_as_serial(path, serial, None, ok(dwl(*RELEARN, "--store", path, "--scheduler", c.scheduler_address)))
        parallel.close_sessions()


@dataclasses.dataclass(frozen=True)
class _Job:
    points: list
    seed: int


def _chunk_sum(job: _Job, chunk: list) -> tuple[list, int, int]:
    return chunk, len(job.points), job.seed


@pytest.mark.slow
def test_a_dask_session_sends_the_points_to_every_worker_once():
    """Calls of one session on the same points (another seed): one scatter of the points, held by both
    workers; a call on other points lets them go; a new session sends them again."""
    tokenize = pytest.importorskip("dask.base").tokenize
    with local_cluster(processes=False, n_workers=2) as c:
        address = c.scheduler_address
        try:
            points = list(range(1000))
            first = parallel.run_chunks(_chunk_sum, range(20), scheduler=address, args=(_Job(points, 0),))
            assert [i for chunk, _, _ in first for i in chunk] == list(range(20))
            assert {(n, s) for _, n, s in first} == {(1000, 0)}
            assert len(first) == parallel.CHUNKS_PER_THREAD * 2  # several chunks per thread, for work stealing
            session = parallel._SESSIONS[address]
            key = session.shared[tokenize(points)].key
            held = session.client.has_what()
            assert len(held) == 2 and all(key in keys for keys in held.values())  # broadcast
            again = parallel.run_chunks(_chunk_sum, range(20), scheduler=address, args=(_Job(points, 1),))
            assert {(n, s) for _, n, s in again} == {(1000, 1)} and session.shared[tokenize(points)].key == key
            other = parallel.run_chunks(_chunk_sum, range(3), scheduler=address, args=(_Job(points[:10], 2),))
            assert {(n, s) for _, n, s in other} == {(10, 2)}
            assert key not in {f.key for f in session.shared.values()}
            parallel.close_sessions()  # the next command
            third = parallel.run_chunks(_chunk_sum, range(4), scheduler=address, args=(_Job(points, 2),))
            assert {(n, s) for _, n, s in third} == {(1000, 2)}
            assert parallel._SESSIONS[address].shared[tokenize(points)].key != key
        finally:
            parallel.close_sessions()
        assert parallel._SESSIONS == {}


@pytest.mark.slow
def test_unreachable_scheduler_is_a_work_error(base: Path, tmp_path: Path, monkeypatch):
    pytest.importorskip("distributed")
    monkeypatch.setattr(parallel, "CONNECT_TIMEOUT", "1s")
    with socket.socket() as s:  # a loopback port with nobody listening
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    path = copy(base, tmp_path)
    before = store_bytes(path)
    refused(dwl(*EVAL, "--store", path, "--scheduler", f"tcp://127.0.0.1:{port}"), "--scheduler",
            "cannot reach the Dask scheduler", f"127.0.0.1:{port}", code=1)
    refused(dwl(*EVAL, "--store", path, "--scheduler", "nohost"), "--scheduler", "'nohost'", "tcp://host:8786")
    assert store_bytes(path) == before


# ---------------------------------------------------------------- --shard and merge: evaluation, relearn
@pytest.fixture(scope="module")
def sharded(base: Path, tmp_path_factory) -> dict:
    """evaluate in 3 shards (one from a Slurm array's environment), relearn in 2; not merged yet."""
    path = copy(base, tmp_path_factory.mktemp("sharded"))
    before = store_bytes(path)
    outs = [ok(dwl(*EVAL, "--store", path, "--shard", "0/3")),
            ok(dwl(*EVAL, "--store", path, env={"SLURM_ARRAY_TASK_ID": "1", "SLURM_ARRAY_TASK_COUNT": "3"})),
            ok(dwl(*EVAL, "--store", path, "--shard", "2/3", "--workers", "2"))]
    rl = [ok(dwl(*RELEARN, "--store", path, "--shard", f"{i}/2", "--shard-out", path.parent / f"rl-{i}.json"))
          for i in range(2)]
    assert store_bytes(path) == before  # a shard never writes the store
    return {"path": path, "eval": [path.parent / f"store.shard-{i}-of-3.json" for i in range(3)],
            "relearn": [path.parent / f"rl-{i}.json" for i in range(2)], "eval_out": outs, "relearn_out": rl}


@pytest.mark.slow
def test_shard_files_hold_their_share(sharded: dict):
    for i, (f, printed) in enumerate(zip(sharded["eval"], sharded["eval_out"])):
        doc = json.loads(f.read_text())
        assert doc["format"] == "dwl-shard" and doc["kind"] == "evaluation" and doc["shard"] == [i, 3]
        runs = [r for r in range(4) if r % 3 == i]
        assert all([r["run"] for r in c["per_run"]] == runs for c in doc["results"])
        assert doc["params"]["seed"] == 0 and doc["params"]["runs"] == 4
        assert json.loads(printed) == {"shard_file": str(f), "kind": "evaluation", "shard": [i, 3],
                                       "fingerprint": doc["fingerprint"], "runs": runs}
    fps = {json.loads(f.read_text())["fingerprint"] for f in sharded["eval"] + sharded["relearn"]}
    assert len(fps) == 2  # one experiment per kind
    doc = json.loads(sharded["relearn"][1].read_text())
    assert doc["kind"] == "relearn" and doc["results"]["repeats"] == [1]


@pytest.mark.slow
def test_merge_equals_the_unsharded_record(sharded: dict, serial: dict, tmp_path: Path):
    path = copy(sharded["path"], tmp_path)
    ev = ok(dwl("merge", *reversed(sharded["eval"]), "--store", path, "--json"))
    rl = ok(dwl("merge", *sharded["relearn"], "--store", path, "--json"))
    _same_as_serial(path, serial, ev, rl)
    for kind, files in (("evaluation", sharded["eval"]), ("relearn", sharded["relearn"])):  # what each shard file is
        assert store.read_records(path, kind)[-1]["shards"] == [hashlib.sha256(f.read_bytes()).hexdigest() for f in files]


def _one_line(r) -> str:
    assert r.exit_code == 0 and r.stderr == "", (r.exit_code, r.stderr, r.exception)
    assert len(r.stdout.splitlines()) == 1, r.stdout
    return r.stdout


@pytest.mark.slow
def test_merging_the_same_shards_again_writes_nothing(sharded: dict, tmp_path: Path):
    """A retried merge job: the same shards (in any order, from a copy, or laid out anew) are recognized and the
    store stays byte for byte; another split of the same experiment is another merge."""
    path = copy(sharded["path"], tmp_path)
    e, r = sharded["eval"], sharded["relearn"]
    ok(dwl("merge", *e, "--store", path))
    ok(dwl("merge", *r, "--store", path))
    before = store_bytes(path)
    pretty = tmp_path / "pretty.json"
    pretty.write_text(json.dumps(json.loads(e[1].read_text()), indent=2))
    for files in (e, [e[2], e[0], e[1]], [e[0], pretty, shutil.copyfile(e[2], tmp_path / "copy.json")]):
        assert _one_line(dwl("merge", *files, "--store", path)) == \
            f"already merged as evaluation record 1 of {path} (the same 3 shards); nothing was written.\n"
    assert json.loads(_one_line(dwl("merge", *r, "--store", path, "--json"))) == \
        {"kind": "relearn", "already_merged": True, "store": str(path), "record": 2}  # after evaluation 1
    assert store_bytes(path) == before
    # the same runs in 2 shards are other shards: a second record, with the same numbers (record 3: relearn is 2)
    halves = [json.loads(ok(dwl(*EVAL, "--store", path, "--shard", f"{i}/2", "--shard-out", tmp_path / f"h{i}.json")))
              ["shard_file"] for i in range(2)]
    assert "evaluation 3 " in ok(dwl("merge", *halves, "--store", path))
    one, two = _records(path, "evaluation")
    assert one == two
    before = store_bytes(path)
    assert "as evaluation record 3" in _one_line(dwl("merge", *halves, "--store", path))
    assert store_bytes(path) == before


@pytest.mark.slow
def test_merge_with_save_sets_the_same_weights(base: Path, sharded: dict, tmp_path: Path):
    one = copy(base, tmp_path / "one")
    ok(dwl(*RELEARN, "--store", one, "--save"))
    two = copy(base, tmp_path / "two")
    files = [ok(dwl(*RELEARN, "--store", two, "--save", "--shard", f"{i}/3")) for i in range(3)]
    assert store.read_summary(two).log_weights == store.read_summary(base).log_weights
    shard_files = [json.loads(f)["shard_file"] for f in files]
    ok(dwl("merge", *shard_files, "--store", two))
    assert store.read_summary(two).log_weights == store.read_summary(one).log_weights != store.read_summary(base).log_weights
    assert _records(two, "relearn") == store.read_records(one, "relearn")
    # merged again (a retried job): recognized although the saved weights changed the store's experiment
    before = store_bytes(two)
    assert "already merged as relearn record 1" in _one_line(dwl("merge", *shard_files, "--store", two))
    assert store_bytes(two) == before


def _edit(src: Path, dst: Path, change) -> Path:
    doc = json.loads(src.read_text())
    change(doc)
    dst.write_text(json.dumps(doc))
    return dst


@pytest.mark.parametrize("case, words", [
    ("missing", ["shard 1 of 3 is missing", "--shard 1/3"]),
    ("missing two", ["shards 0, 2 of 3 are missing"]),
    ("duplicate", ["copy.json", "store.shard-1-of-3.json", "both shard 1/3"]),
    ("twice", ["store.shard-1-of-3.json is given twice"]),
    ("mixed N", ["store.shard-0-of-3.json is shard 0/3", "half.json is 1/2"]),
    ("mixed kinds", ["kind evaluation", "r.json is of kind relearn"]),
    ("other experiment", ["different experiments"]),
    ("other store", ["another experiment than store"]),
    ("not json", ["not a complete dwl shard file", "not JSON"]),
    ("not a shard", ["not a complete dwl shard file", "'format'"]),
    ("runs missing", ["results malformed"]),
    ("runs past the bound", ["results malformed", "'runs' is 1000000000000, expected 1 to 10000"]),
    ("nested too deeply", ["not a complete dwl shard file", "nested too deeply"]),
    ("no file", ["no such shard file"]),
    ("reproduce out", ["--out", "only reproduce shards"]),
])
@pytest.mark.slow
def test_merge_refusals_leave_the_store_untouched(case: str, words: list[str], sharded: dict, tmp_path: Path):
    path = copy(sharded["path"], tmp_path)
    e = sharded["eval"]
    extra: list = []
    if case == "missing":
        files = [e[0], e[2]]
    elif case == "missing two":
        files = [e[1]]
    elif case == "duplicate":
        files = [*e, shutil.copyfile(e[1], tmp_path / "copy.json")]
    elif case == "twice":
        files = [*e, e[1]]
    elif case == "mixed N":
        ok(dwl("evaluate", "--store", path, *EVAL[1:], "--shard", "1/2", "--shard-out", tmp_path / "half.json"))
        files = [e[0], tmp_path / "half.json"]
    elif case == "mixed kinds":
        ok(dwl("relearn-weights", "--store", path, *RELEARN[1:], "--shard", "2/3", "--shard-out", tmp_path / "r.json"))
        files = [e[0], e[1], tmp_path / "r.json"]
    elif case == "other experiment":
        files = [_edit(e[0], tmp_path / "e0.json", lambda d: d.update(fingerprint="0" * 64)), e[1], e[2]]
    elif case == "other store":
        store.transaction(path, lambda tx: tx.set_log_weights({"T": 0.5}))
        files = e
    elif case == "not json":
        (tmp_path / "bad.json").write_text("{not json")
        files = [tmp_path / "bad.json"]
    elif case == "not a shard":
        files = [_edit(e[0], tmp_path / "x.json", lambda d: d.update(format="other")), e[1], e[2]]
    elif case == "runs missing":
        files = [_edit(e[0], tmp_path / "x.json", lambda d: d["results"][0]["per_run"].pop()), e[1], e[2]]
    elif case == "runs past the bound":
        files = [_edit(e[0], tmp_path / "x.json", lambda d: d["params"].update(runs=10**12)), e[1], e[2]]
    elif case == "nested too deeply":
        (tmp_path / "deep.json").write_text("[" * 50_000 + "]" * 50_000)
        files = [tmp_path / "deep.json", e[1], e[2]]
    elif case == "no file":
        files = [tmp_path / "nothing.json"]
    else:
        files, extra = e, ["--out", tmp_path]
    before = store_bytes(path)
    refused(dwl("merge", *files, "--store", path, *extra), *words)
    assert store_bytes(path) == before


# ---------------------------------------------------------------- bad options
@pytest.mark.parametrize("args, words", [
    (["--workers", "0"], ["--workers", "at least 1", "got 0"]),
    (["--workers", "-2"], ["--workers", "got -2"]),
    (["--shard", "3/2"], ["--shard", "0 <= I < N", "'3/2'"]),
    (["--shard", "x"], ["--shard", "'x'"]),
    (["--shard", "0/0"], ["--shard", "'0/0'"]),
    (["--shard", "4/5"], ["--shard 4/5", "5 shards for"]),
    (["--shard-out", "{d}/s.json"], ["--shard-out", "needs --shard"]),
    (["--shard", "0/2", "--shard-out", "{d}/nodir/s.json"], ["--shard-out", "does not exist"]),
])
@pytest.mark.parametrize("cmd", [["evaluate", "--runs", "4"], ["relearn-weights", "--runs", "1", "--repeats", "4"]])
def test_bad_parallel_options_exit_2(base: Path, tmp_path: Path, cmd: list[str], args: list[str], words: list[str]):
    path = copy(base, tmp_path)
    before = store_bytes(path)
    refused(dwl(*cmd, "--store", path, *[a.format(d=tmp_path) for a in args]), *words)
    assert store_bytes(path) == before and sorted(p.name for p in tmp_path.iterdir()) == ["store"]


def test_a_shard_file_is_never_overwritten(base: Path, tmp_path: Path):
    path = copy(base, tmp_path)
    (tmp_path / "store.shard-0-of-2.json").write_text("old")
    refused(dwl("evaluate", "--store", path, "--runs", "2", "--shard", "0/2"), "shard-0-of-2.json", "exists already")
    assert (tmp_path / "store.shard-0-of-2.json").read_text() == "old"


@pytest.mark.parametrize("args, words", [(["--workers", "0"], ["--workers"]), (["--shard", "3/2"], ["--shard"]),
                                         (["--shard", "2/3"], ["3 shards for 2 seeds"])])
def test_reproduce_bad_parallel_options(tmp_path: Path, args: list[str], words: list[str]):
    refused(dwl("reproduce", "--out", tmp_path / "r", *SMALL, *args), *words)
    assert not (tmp_path / "r").exists()


# ---------------------------------------------------------------- reproduce
def _summary(out: Path) -> dict:
    s = json.loads((out / "summary.json").read_text())
    for r in s["results"]:
        assert Path(r.pop("dir")) == out / f"seed-{r['seed']}"
    return s


@pytest.fixture(scope="module")
def reproduced(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("rep") / "serial"
    ok(dwl("reproduce", "--out", out, *SMALL))
    return out


@pytest.mark.slow
def test_reproduce_seeds_on_workers_and_dask_equal_serial(reproduced: Path, cluster: str, tmp_path: Path):
    for name, extra in (("workers", ["--workers", "2"]), ("dask", ["--scheduler", cluster])):
        out = tmp_path / name
        ok(dwl("reproduce", "--out", out, *SMALL, *extra))
        assert _summary(out) == _summary(reproduced)
        assert (out / "report.md").read_text() == (reproduced / "report.md").read_text()
        for k in (0, 1):
            assert store.read_records(out / f"seed-{k}" / "store", "evaluation") == \
                store.read_records(reproduced / f"seed-{k}" / "store", "evaluation")


@pytest.mark.slow
def test_reproduce_shards_merge_into_the_serial_report(reproduced: Path, tmp_path: Path):
    out = tmp_path / "sharded"
    printed = [json.loads(ok(dwl("reproduce", "--out", out, *SMALL, "--shard", f"{i}/2", "--json"))) for i in (1, 0)]
    assert [p["seeds"] for p in printed] == [[1], [0]]
    assert sorted(p.name for p in out.iterdir()) == ["seed-0", "seed-1", "shard-0-of-2.json", "shard-1-of-2.json"]
    shard_files = [out / "shard-0-of-2.json", out / "shard-1-of-2.json"]
    refused(dwl("merge", shard_files[0]), "shard 1 of 2 is missing")
    assert "claims" in ok(dwl("merge", *shard_files))
    assert _summary(out) == _summary(reproduced)
    assert (out / "report.md").read_text() == (reproduced / "report.md").read_text()
    written = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    for extra in ([], ["--out", out]):  # merged again (a retried job): the same files, byte for byte
        assert _one_line(dwl("merge", *shard_files, *extra)) == \
            f"already merged: {out} holds the report.md and summary.json of these 2 shards; nothing was written.\n"
    assert json.loads(_one_line(dwl("merge", *shard_files, "--json"))) == \
        {"kind": "reproduce", "already_merged": True, "out": str(out)}
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == written
    (out / "report.md").write_text("an old report")  # not this merge's: refused as before, replaced with --force
    refused(dwl("merge", *shard_files), "report.md", "exists already")
    assert "claims" in ok(dwl("merge", *shard_files, "--force"))
    assert (out / "report.md").read_text() == (reproduced / "report.md").read_text()
    # a shard of a reproduction with other settings is another experiment
    other = tmp_path / "other"
    ok(dwl("reproduce", "--out", other, *SMALL, "--profile", "expert", "--shard", "1/2"))
    refused(dwl("merge", shard_files[0], other / "shard-1-of-2.json", "--out", tmp_path), "different experiments")


@pytest.mark.slow
def test_one_seed_spreads_its_evaluation_and_relearning(tmp_path: Path, monkeypatch):
    """One seed on 2 workers: a helper started after the demonstration (if a core is spare) shares the evaluation
    and relearning when it pays; forced to share (waiting for the helper), or left with no core to spare (no
    helper is started), the same numbers as serial."""
    one = ["--seeds", "1", *SMALL[2:4], "--evaluate-runs", "3", "--relearn-runs", "2", "--relearn-repeats", "3", "--quiet"]
    shared, started = [], []
    pays, init = parallel.Helpers.pays, parallel.Helpers.__init__

    def always(self) -> bool:
        while not self.ready():
            pass
        shared.append(pays(self))
        return shared[-1]

    def counted(self, *a, **k) -> None:
        started.append(a[0])
        init(self, *a, **k)

    monkeypatch.setattr(parallel.Helpers, "__init__", counted)

    runs = {}
    for name, extra, spare in (("serial", [], None), ("workers", ["--workers", "2"], None),
                               ("shared", ["--workers", "2"], 99.0), ("unshared", ["--workers", "2"], -99.0)):
        if spare is not None:
            monkeypatch.setattr(parallel, "SPARE", spare)
            monkeypatch.setattr(parallel.Helpers, "pays", always)
        ok(dwl("reproduce", "--out", tmp_path / name, *one, *extra))
        s = json.loads((tmp_path / name / "summary.json").read_text())
        assert s["results"][0].pop("dir") == str(tmp_path / name)
        runs[name] = (s, (tmp_path / name / "report.md").read_text())
    assert shared == [True] and started[-1:] == [1] and len(started) <= 2  # the unshared run started none
    for name in ("workers", "shared", "unshared"):
        assert runs[name] == runs["serial"], name


# ---------------------------------------------------------------- reproduce --scenario (issue 14)
SCENARIOS = ["--scenario", "teachers,corrupted", "--rules", "paper,softmax-mean", "--seeds", "3", "--practice-runs", "2",
             "--scenario-evaluate-runs", "2", "--bandwidth", "0.05", "--quiet"]


def _scenario_summary(out: Path) -> dict:
    s = json.loads((out / "summary.json").read_text())
    for r in s["results"]:
        r.pop("dir")
    return s


@pytest.mark.slow
def test_scenarios_give_the_same_numbers_however_split(cluster: str, tmp_path: Path):
    """Serial, on 2 workers, on a Dask cluster and in 3 shards merged: the same summary.json and report.md."""
    outs = {}
    for name, extra in (("serial", []), ("workers", ["--workers", "2"]), ("dask", ["--scheduler", cluster])):
        ok(dwl("reproduce", "--out", tmp_path / name, *SCENARIOS, *extra))
        outs[name] = _scenario_summary(tmp_path / name), (tmp_path / name / "report.md").read_text()
    sharded = tmp_path / "sharded"
    for i in (2, 0, 1):
        ok(dwl("reproduce", "--out", sharded, *SCENARIOS, "--shard", f"{i}/3"))
    ok(dwl("merge", *sorted(sharded.glob("shard-*.json"))))
    outs["sharded"] = _scenario_summary(sharded), (sharded / "report.md").read_text()
    assert outs["serial"][0]["rules"]["softmax-mean"]["corrupted"]["n_seeds"] == 3
    for name in ("workers", "dask", "sharded"):
        assert outs[name] == outs["serial"], name


def _without_seconds(d):
    if isinstance(d, dict):
        return {k: _without_seconds(v) for k, v in d.items() if k != "seconds"}
    return [_without_seconds(v) for v in d] if isinstance(d, list) else d


@pytest.mark.slow
def test_methods_give_the_same_numbers_however_split(tmp_path: Path):
    """--methods (issue 19): serial and 2 shards merged give the same summary but for the seconds, which are timed."""
    args = ["--scenario", "corrupted", "--rules", "softmax-mean", "--seeds", "3", "--practice-runs", "2",
            "--scenario-evaluate-runs", "2", "--bandwidth", "0.05", "--quiet", "--methods", "uniform,leave-one-out,noise-em,dwbc"]
    ok(dwl("reproduce", "--out", tmp_path / "serial", *args))
    sharded = tmp_path / "sharded"
    for i in (1, 0):
        ok(dwl("reproduce", "--out", sharded, *args, "--shard", f"{i}/2"))
    ok(dwl("merge", *sorted(sharded.glob("shard-*.json"))))
    serial, merged = _scenario_summary(tmp_path / "serial"), _scenario_summary(sharded)
    assert merged["methods"]["leave-one-out"]["corrupted"]["n_seeds"] == 3
    assert _without_seconds(merged) == _without_seconds(serial)
