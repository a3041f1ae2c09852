"""`dwl export --format lerobot` and its import: the files read as LeRobot's v3.0 loader reads them (pyarrow)."""

from __future__ import annotations

import json
import shutil
import sys
from importlib.util import find_spec
from pathlib import Path

import numpy as np
import pytest
from helpers import dwl, raised, refused

from dwl_cli import store
from dwl_cli.app.export import export
from dwl_cli.errors import InputError

needs_arrow = pytest.mark.skipif(find_spec("pyarrow") is None, reason="needs pyarrow (the extra 'lerobot')")
ARROW = {"float32": "float", "float64": "double", "int64": "int64", "bool": "bool", "string": "string"}
STATS = {"min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99"}


@pytest.fixture(scope="module")
def exported(practiced: Path, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("lerobot") / "ds"
    r = dwl("export", "--format", "lerobot", out, "--store", practiced, "--weights", "learned")
    assert r.exit_code == 0, r.stderr
    return out


def frames(out: Path):
    import pyarrow.parquet as pq  # lazy: start-up time

    return pq.read_table(out / "data" / "chunk-000" / "file-000.parquet")


@needs_arrow
def test_export_then_import_gives_back_every_source_with_the_same_points(practiced, exported, tmp_path):
    r = dwl("demonstrate", "--store", tmp_path / "back", "--teacher-file", exported, "--json")
    assert r.exit_code == 0, r.stderr
    points, back = store.read_all_points(practiced), store.read_all_points(tmp_path / "back")
    assert list(back) == list(points)
    for name, (obs, act) in points.items():
        np.testing.assert_array_equal(back[name][0], obs)
        np.testing.assert_array_equal(back[name][1], act)
    kinds = {s.name: s.kind for s in store.read_summary(practiced).sources}
    assert {s.name: s.kind for s in store.read_summary(tmp_path / "back").sources} == kinds
    rows = [json.loads(line) for line in r.stdout.splitlines() if line.strip()]
    assert {row["source"]: row["points"] for row in rows} == {n: len(o) for n, (o, _) in points.items()}


@needs_arrow
def test_info_features_match_the_data_files_schema_as_lerobots_loader_reads_them(exported):
    info = json.loads((exported / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 30 and info["video_path"] is None
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    table = frames(exported)
    feats = info["features"]
    assert table.column_names == list(feats)
    assert list(feats)[-5:] == ["timestamp", "frame_index", "episode_index", "index", "task_index"]
    for key, ft in feats.items():
        t = table.schema.field(key).type
        if ft["shape"] == [1]:  # datasets.Value: a scalar column
            assert str(t) == ARROW[ft["dtype"]], key
        else:  # datasets.Sequence(length=n): a fixed-size list
            assert t.list_size == ft["shape"][0] and str(t.value_type) == ARROW[ft["dtype"]], key
    assert feats["observation.state"]["names"] == ["lr", "cr", "rr", "ratio", "flag"]
    assert feats["action"]["shape"] == [2]
    assert info["total_frames"] == table.num_rows
    np.testing.assert_array_equal(table.column("index").to_numpy(), np.arange(table.num_rows))


@needs_arrow
def test_the_episodes_table_ranges_match_index_and_frame_index(exported):
    import pyarrow.parquet as pq  # lazy: start-up time

    info = json.loads((exported / "meta" / "info.json").read_text())
    eps = pq.read_table(exported / "meta" / "episodes" / "chunk-000" / "file-000.parquet").to_pydict()
    table = frames(exported).to_pydict()
    assert len(eps["episode_index"]) == info["total_episodes"] == len(set(table["episode_index"]))
    assert info["splits"] == {"train": f"0:{info['total_episodes']}"}
    tasks = pq.read_table(exported / "meta" / "tasks.parquet")
    assert json.loads(tasks.schema.metadata[b"pandas"])["index_columns"] == ["task"]  # pd.read_parquet's index
    assert tasks.column("task_index").to_pylist() == [0] and info["total_tasks"] == 1
    for i, (start, end, n) in enumerate(zip(eps["dataset_from_index"], eps["dataset_to_index"], eps["length"])):
        assert eps["episode_index"][i] == i and end - start == n and eps["tasks"][i] == tasks.column("task").to_pylist()
        assert table["index"][start:end] == list(range(start, end))
        assert set(table["episode_index"][start:end]) == {i} and table["frame_index"][start:end] == list(range(n))
        assert len(set(table["source"][start:end])) == 1 and len(set(table["run"][start:end])) == 1
        assert eps["stats/action/count"][i] == [n]
    assert eps["dataset_to_index"][-1] == info["total_frames"]


@needs_arrow
def test_stats_json_holds_lerobots_stats_of_every_numeric_feature(exported):
    info = json.loads((exported / "meta" / "info.json").read_text())
    stats = json.loads((exported / "meta" / "stats.json").read_text())
    table = frames(exported)
    numeric = [k for k, ft in info["features"].items() if ft["dtype"] != "string"]
    assert sorted(stats) == sorted(numeric)
    for key in numeric:
        assert set(stats[key]) == STATS, key
        width = info["features"][key]["shape"][0]
        assert all(len(stats[key][s]) == width for s in STATS - {"count"}) and stats[key]["count"] == [table.num_rows]
    state = np.array(table.column("observation.state").to_pylist(), dtype=np.float64)
    np.testing.assert_allclose(stats["observation.state"]["mean"], state.mean(0))
    np.testing.assert_allclose(stats["observation.state"]["std"], state.std(0))
    np.testing.assert_allclose(stats["observation.state"]["min"], state.min(0))
    np.testing.assert_allclose(stats["observation.state"]["q50"], np.quantile(state, 0.5, axis=0))


@needs_arrow
def test_weights_are_each_frames_source_weight_relative_to_the_largest(practiced, exported, tmp_path):
    import pyarrow.parquet as pq  # lazy: start-up time

    log_w = store.read_summary(practiced).log_weights
    top = max(log_w.values())
    table = frames(exported).to_pydict()
    for source, weight in zip(table["source"], table["weight"]):
        assert weight == pytest.approx(np.exp(log_w[source] - top), rel=1e-6)
    assert max(table["weight"]) == 1.0
    side = pq.read_table(exported / "sample_weights.parquet").to_pydict()  # what LeRobot's "static" weighter reads
    assert side == {"index": table["index"], "weight": table["weight"]}
    plain = tmp_path / "plain"
    assert dwl("export", "--format", "lerobot", plain, "--store", practiced).exit_code == 0
    assert "weight" not in frames(plain).column_names and not (plain / "sample_weights.parquet").exists()
    assert "weight" not in json.loads((plain / "meta" / "info.json").read_text())["features"]
    equal = tmp_path / "equal"
    assert dwl("export", "--format", "lerobot", equal, "--store", practiced, "--weights", "equal").exit_code == 0
    assert set(frames(equal).column("weight").to_pylist()) == {1.0}


@needs_arrow
def test_bad_weights_and_weights_for_another_format_are_refused(practiced, tmp_path):
    refused(dwl("export", "--format", "lerobot", tmp_path / "a", "--store", practiced, "--weights", "3"),
            "--weights 3", "no weights record", "dwl weigh")
    refused(dwl("export", "--format", "minari", tmp_path / "b", "--store", practiced, "--weights", "learned"),
            "--weights: only applies to --format lerobot")
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_without_pyarrow_lerobot_is_refused_with_the_extra_to_install(practiced, tmp_path, monkeypatch):
    for name in ("pyarrow", "pyarrow.parquet"):
        monkeypatch.setitem(sys.modules, name, None)  # import pyarrow raises ImportError
    out = tmp_path / "ds"
    refused(raised(InputError, export, practiced, format="lerobot", out=out), "pip install 'dwl-lfd[lerobot]'")
    assert not out.exists()


@needs_arrow
def test_without_pandas_the_export_is_refused_with_the_extra_to_install(practiced, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "pandas", None)  # import pandas raises ImportError
    out = tmp_path / "ds"
    refused(raised(InputError, export, practiced, format="lerobot", out=out), "pandas", "pip install 'dwl-lfd[lerobot]'")
    assert not out.exists()


@needs_arrow
def test_a_dataset_of_other_shapes_or_versions_is_refused_with_one_line(exported, tmp_path):
    for edit, fragments in (
        (lambda i: i["features"]["observation.state"].update(shape=[6]), ("features.observation.state", "shape [5]")),
        (lambda i: i["features"].pop("action"), ("features.action", "no such feature")),
        (lambda i: i.update(codebase_version="v2.1"), ("codebase_version", "v3.0")),
    ):
        bad = tmp_path / "bad"
        shutil.rmtree(bad, ignore_errors=True)
        shutil.copytree(exported, bad)
        info = json.loads((bad / "meta" / "info.json").read_text())
        edit(info)
        (bad / "meta" / "info.json").write_text(json.dumps(info))
        refused(dwl("demonstrate", "--store", tmp_path / "s", "--teacher-file", bad), *fragments)
        assert not (tmp_path / "s").exists()


@needs_arrow
def test_a_dataset_without_source_columns_goes_to_the_source_option(exported, tmp_path):
    import pyarrow.parquet as pq  # lazy: start-up time

    bare = tmp_path / "bare"
    shutil.copytree(exported, bare)
    (bare / "meta" / "dwl.json").unlink()
    data = bare / "data" / "chunk-000" / "file-000.parquet"
    table = pq.read_table(data)
    keep = [c for c in table.column_names if c not in ("source", "kind", "run", "weight", "dwl.observation", "dwl.action")]
    pq.write_table(table.select(keep), data)
    r = dwl("demonstrate", "--store", tmp_path / "s", "--teacher-file", bare, "--source", "L", "--json")
    assert r.exit_code == 0, r.stderr
    (obs, act), = store.read_all_points(tmp_path / "s").values()
    assert list(store.read_all_points(tmp_path / "s")) == ["L"] and len(obs) == table.num_rows
    np.testing.assert_array_equal(obs, np.array(table.column("observation.state").to_pylist(), dtype=np.float32))
