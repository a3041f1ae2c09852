"""The LeRobot format: a v3.0 dataset directory of low-dimensional frames (no video), as LeRobot's
``LeRobotDataset`` writes and loads it (parquet through pyarrow, the ``lerobot`` extra)::

    DIR/meta/info.json          codebase_version v3.0, fps, total_*, splits, data_path, features
    DIR/meta/stats.json         per feature: min, max, mean, std, count, q01 q10 q50 q90 q99
    DIR/meta/tasks.parquet      task (the pandas index, written by pandas), task_index
    DIR/meta/episodes/chunk-000/file-000.parquet   episode_index, tasks, length, data/chunk_index,
                                data/file_index, dataset_from_index, dataset_to_index, stats/<feature>/<stat>,
                                meta/episodes/chunk_index, meta/episodes/file_index
    DIR/meta/dwl.json           dwl's: env_spec, sources [{name, kind}], weights
    DIR/data/chunk-000/file-000.parquet   one row a frame: observation.state (5,) f4, action (2,) f4,
                                next.reward f4, next.done bool, source str, kind str, run i8, [weight f4],
                                dwl.observation (5,) f8, dwl.action (2,) f8 (the exact values),
                                timestamp f4, frame_index, episode_index, index, task_index i8
    DIR/sample_weights.parquet  with --weights: index i8, weight f4 (LeRobot's "static" sample weighter)
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from dwl_cli import DISTRIBUTION, __version__
from dwl_cli.core.models import RobotConfig, TrackConfig
from dwl_cli.core.spaces import ACT_NAMES, OBS_NAMES
from dwl_cli.errors import InputError
from dwl_cli.files.fs import read_input, write_new
from dwl_cli.files.loaders import parser_limit
from dwl_cli.formats.common import (
    ExportData,
    Foreign,
    Imported,
    NamedEnv,
    check_env_name,
    env_from_spec,
    env_spec,
    env_spec_json,
    named_env,
    replacing,
    widths,
)
from dwl_cli.formats.reading import SourceGroups, source_kinds

NAME = "lerobot"
WHAT = "a LeRobot dataset directory"
DIRECTORY = True
LAYOUT = "meta/info.json, data/chunk-000/file-000.parquet"
OUT = "the dataset directory (OUT/meta/info.json, OUT/data/...)"
OPTIONS: tuple[str, ...] = ("weights",)
READ_OPTIONS: tuple[str, ...] = ()
CODEBASE_VERSION = "v3.0"  # lerobot.datasets.dataset_metadata.CODEBASE_VERSION
CHUNKS_SIZE, DATA_FILES_MB, VIDEO_FILES_MB = 1000, 100, 200  # lerobot.datasets.utils.DEFAULT_*
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
EPISODES_PATH = "meta/episodes/chunk-000/file-000.parquet"
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)  # lerobot.datasets.compute_stats.DEFAULT_QUANTILES
STATE, ACTION, WEIGHT = "observation.state", "action", "weight"
EXACT_STATE, EXACT_ACTION = "dwl.observation", "dwl.action"
ROBOT_TYPE = "dwl_unicycle"
INSTALL = f"pip install '{DISTRIBUTION}[lerobot]'"


def _arrow() -> Any:
    try:
        import pyarrow  # lazy: start-up time, and pyarrow is the optional extra 'lerobot'
        import pyarrow.parquet  # noqa: F401  lazy: start-up time
    except ImportError:
        raise InputError(f"LeRobot datasets need pyarrow, which is not installed; run `{INSTALL}` "
                         "(from a clone: pip install '.[lerobot]').") from None
    return pyarrow


def check_options(*, weights: object = None) -> None:
    """Nothing to check here: `dwl export` resolves ``--weights`` against the store."""
    del weights


def _feature(dtype: str, shape: int, names: list[str] | None = None) -> dict:
    return {"dtype": dtype, "shape": [shape], "names": names}


def features(weighted: bool) -> dict[str, dict]:
    """info.json's ``features``, in the data file's column order (LeRobot's default ones last)."""
    out = {STATE: _feature("float32", 5, list(OBS_NAMES)), ACTION: _feature("float32", 2, list(ACT_NAMES)),
           "next.reward": _feature("float32", 1), "next.done": _feature("bool", 1),
           "source": _feature("string", 1), "kind": _feature("string", 1), "run": _feature("int64", 1)}
    if weighted:
        out[WEIGHT] = _feature("float32", 1)
    out |= {EXACT_STATE: _feature("float64", 5, list(OBS_NAMES)), EXACT_ACTION: _feature("float64", 2, list(ACT_NAMES)),
            "timestamp": _feature("float32", 1), "frame_index": _feature("int64", 1),
            "episode_index": _feature("int64", 1), "index": _feature("int64", 1), "task_index": _feature("int64", 1)}
    return out


def stats(values: np.ndarray) -> dict[str, list]:
    """LeRobot's stats of one feature over (n,) or (n, d) values: min, max, mean, std, count, q01 ... q99."""
    v = np.asarray(values, dtype=np.float64).reshape(len(values), -1)
    out = {"min": v.min(0), "max": v.max(0), "mean": v.mean(0), "std": v.std(0)}
    out = {k: x.tolist() for k, x in out.items()} | {"count": [int(len(v))]}
    return out | {f"q{int(q * 100):02d}": np.quantile(v, q, axis=0).tolist() for q in QUANTILES}


def _columns(data: ExportData, weights: Mapping[str, float] | None, fps: int) -> dict[str, np.ndarray]:
    """Every frame's values per feature, frames in episode order."""
    eps = data.episodes
    steps = np.array([e.steps for e in eps], dtype=np.int64)
    frame = np.concatenate([np.arange(n, dtype=np.int64) for n in steps])
    done = np.concatenate([(np.arange(e.steps) == e.steps - 1) & e.terminated for e in eps])
    cols = {"obs": np.concatenate([e.obs for e in eps]), "act": np.concatenate([e.act for e in eps]),
            "next.reward": np.concatenate([e.rewards for e in eps]).astype(np.float32), "next.done": done,
            "source": np.repeat(np.array([e.source for e in eps], dtype=object), steps),
            "kind": np.repeat(np.array([e.kind for e in eps], dtype=object), steps),
            "run": np.repeat(np.array([e.run for e in eps], dtype=np.int64), steps)}
    if weights is not None:
        cols[WEIGHT] = np.repeat(np.array([weights[e.source] for e in eps], dtype=np.float32), steps)
    return cols | {"timestamp": (frame / fps).astype(np.float32), "frame_index": frame,
                   "episode_index": np.repeat(np.arange(len(eps), dtype=np.int64), steps),
                   "index": np.arange(int(steps.sum()), dtype=np.int64),
                   "task_index": np.zeros(int(steps.sum()), dtype=np.int64)}


def _table(pa: Any, cols: dict[str, np.ndarray], feats: dict[str, dict]) -> Any:
    """The data table with LeRobot's arrow types: fixed-size lists for vectors, scalars for shape (1,)."""
    values = {STATE: cols["obs"], ACTION: cols["act"], EXACT_STATE: cols["obs"], EXACT_ACTION: cols["act"]} | cols
    arrays = {}
    for key, ft in feats.items():
        dtype = pa.string() if ft["dtype"] == "string" else pa.from_numpy_dtype(np.dtype(ft["dtype"]))
        v = values[key]
        if ft["shape"] == [1]:
            arrays[key] = pa.array(v.tolist() if ft["dtype"] == "string" else v, type=dtype)
        else:
            flat = pa.array(np.ascontiguousarray(v, dtype=ft["dtype"]).reshape(-1), type=dtype)
            arrays[key] = pa.FixedSizeListArray.from_arrays(flat, ft["shape"][0])
    return pa.table(arrays)


def _parquet(pa: Any, table: Any) -> bytes:
    sink = pa.BufferOutputStream()
    pa.parquet.write_table(table, sink, compression="snappy")
    return sink.getvalue().to_pybytes()


def _tasks_table(pa: Any, task: str) -> Any:
    """tasks.parquet as LeRobot writes it: pandas' ``DataFrame({"task_index": [0]}, index=Index([task], name="task"))``
    (its index is the task, which LeRobot's loader reads back with pandas)."""
    try:
        import pandas  # lazy: start-up time, and pandas is in the optional extra 'lerobot'
    except ImportError:
        raise InputError(f"LeRobot datasets need pandas for meta/tasks.parquet, which is not installed; run `{INSTALL}` "
                         "(from a clone: pip install '.[lerobot]').") from None
    frame = pandas.DataFrame({"task_index": pandas.array([0], dtype="int64")}, index=pandas.Index([task], name="task"))
    return pa.Table.from_pandas(frame)


def _episodes_table(pa: Any, cols: dict[str, np.ndarray], feats: dict[str, dict], steps: np.ndarray, task: str) -> Any:
    """One row an episode, the columns LeRobot's ``save_episode`` writes, in its order."""
    ends = np.cumsum(steps)
    starts = ends - steps
    n = len(steps)
    rows: dict[str, list] = {"episode_index": list(range(n)), "tasks": [[task]] * n, "length": steps.tolist(),
                             "data/chunk_index": [0] * n, "data/file_index": [0] * n,
                             "dataset_from_index": starts.tolist(), "dataset_to_index": ends.tolist()}
    per_episode = [{key: stats(_stat_values(cols, key)[s:e]) for key, ft in feats.items() if ft["dtype"] != "string"}
                   for s, e in zip(starts, ends)]
    for key, ft in feats.items():
        if ft["dtype"] == "string":
            continue
        for stat in per_episode[0][key]:
            rows[f"stats/{key}/{stat}"] = [ep[key][stat] for ep in per_episode]
    rows |= {"meta/episodes/chunk_index": [0] * n, "meta/episodes/file_index": [0] * n}
    return pa.Table.from_pydict(rows)


def _stat_values(cols: dict[str, np.ndarray], key: str) -> np.ndarray:
    v = cols[{STATE: "obs", ACTION: "act", EXACT_STATE: "obs", EXACT_ACTION: "act"}.get(key, key)]
    return v.astype(np.float32) if key in (STATE, ACTION) else v


def write(out: Path, data: ExportData, *, force: bool = False, weights: Mapping[str, float] | None = None) -> None:
    """Write ``data`` as the LeRobot dataset directory ``out``; ``weights``: source -> per-frame sample weight."""
    pa = _arrow()
    fps = int(round(1 / data.robot.dt))
    feats = features(weights is not None)
    cols = _columns(data, weights, fps)
    steps = np.array([e.steps for e in data.episodes], dtype=np.int64)
    task = f"drive the {data.track.name} track to its finish"
    total = int(steps.sum())
    info = {"codebase_version": CODEBASE_VERSION, "robot_type": ROBOT_TYPE, "total_episodes": len(steps),
            "total_frames": total, "total_tasks": 1, "chunks_size": CHUNKS_SIZE,
            "data_files_size_in_mb": DATA_FILES_MB, "video_files_size_in_mb": VIDEO_FILES_MB, "fps": fps,
            "splits": {"train": f"0:{len(steps)}"}, "data_path": DATA_PATH, "video_path": None, "features": feats}
    dataset_stats = {key: stats(_stat_values(cols, key)) for key, ft in feats.items() if ft["dtype"] != "string"}
    dwl = {"dwl_version": __version__, "env_spec": env_spec_json(data.track, data.robot),
           "sources": [{"name": n, "kind": k} for n, k in data.sources],
           **({"weights": dict(weights)} if weights is not None else {})}
    with replacing(out, force, directory=DIRECTORY) as tmp:
        for d in ("data/chunk-000", "meta/episodes/chunk-000"):
            (tmp / d).mkdir(parents=True)
        write_new(tmp / DATA_PATH.format(chunk_index=0, file_index=0), _parquet(pa, _table(pa, cols, feats)))
        write_new(tmp / EPISODES_PATH, _parquet(pa, _episodes_table(pa, cols, feats, steps, task)))
        write_new(tmp / "meta" / "tasks.parquet", _parquet(pa, _tasks_table(pa, task)))
        write_new(tmp / "meta" / "info.json", json.dumps(info, indent=4).encode())
        write_new(tmp / "meta" / "stats.json", json.dumps(dataset_stats, indent=4).encode())
        write_new(tmp / "meta" / "dwl.json", json.dumps(dwl, indent=4).encode())
        if weights is not None:
            table = pa.table({"index": pa.array(cols["index"]), WEIGHT: pa.array(cols[WEIGHT])})
            write_new(tmp / "sample_weights.parquet", _parquet(pa, table))


# ---------------------------------------------------------------- reading
def sniff(path: Path) -> bool:
    """A directory holding meta/info.json."""
    return Path(path).is_dir() and (Path(path) / "meta" / "info.json").is_file()


def _json(path: Path, what: str) -> Any:
    try:
        return json.loads(read_input(path, what))
    except (OSError, ValueError, RecursionError) as e:
        raise InputError(f"{path}: {parser_limit(e) or f'not readable JSON ({e})'}.") from None


def _info(path: Path, foreign: Foreign | None = None) -> dict:
    where = path / "meta" / "info.json"
    info = _json(where, "a LeRobot meta/info.json")
    if not isinstance(info, dict) or not str(info.get("codebase_version", "")).startswith("v3."):
        got = info.get("codebase_version") if isinstance(info, dict) else info
        raise InputError(f"{where}: codebase_version: expected LeRobot's v3.0 format, got {str(got)[:40]!r}; "
                         "convert it with lerobot's convert_dataset_v21_to_v30.")
    feats = info.get("features") if isinstance(info.get("features"), dict) else {}
    d, q = widths(foreign)
    for key, width, what in ((STATE, d, "observations"), (ACTION, q, "actions")):
        ft = feats.get(key)
        shape = ft.get("shape") if isinstance(ft, dict) else None
        if shape != [width] and foreign is not None:
            raise InputError(f"{where}: features.{key}: expected shape [{width}] (env '{foreign.env_id}''s {what}), "
                             f"got {'no such feature' if ft is None else shape}; check --env.")
        if shape != [width]:
            raise InputError(f"{where}: features.{key}: expected shape [{width}] (dwl's {what}), got "
                             f"{'no such feature' if ft is None else shape}; import a dataset recorded on dwl's racetrack, or give "
                             "--env ID, the env it was recorded in.")
    return info


def _dwl(path: Path) -> dict:
    where = path / "meta" / "dwl.json"
    got = _json(where, "dwl's meta/dwl.json") if where.is_file() else {}
    return got if isinstance(got, dict) else {}


def _matrix(path: Path, table: Any, key: str, width: int) -> np.ndarray:
    col = table.column(key).combine_chunks()
    try:
        values = np.asarray(col.flatten(), dtype=np.float64)
    except (AttributeError, TypeError, ValueError):
        values = np.zeros(0)
    if values.size != len(col) * width:
        raise InputError(f"{path}: data column '{key}': expected {width} numbers a frame, got {col.type}; "
                         "import a dataset recorded on dwl's racetrack.")
    return values.reshape(len(col), width)


def _frames(path: Path) -> Any:
    pa = _arrow()
    files = sorted((path / "data").glob("*/*.parquet"))
    if not files:
        raise InputError(f"{path}: no data/chunk-*/file-*.parquet; expected a LeRobot v3.0 dataset directory.")
    try:
        return pa.concat_tables([pa.parquet.read_table(f) for f in files], promote_options="default")
    except (OSError, pa.ArrowException) as e:
        raise InputError(f"{path}: the data files cannot be read as parquet ({str(e)[:120]}).") from None


def read(path: Path, *, foreign: Foreign | None = None) -> Imported:
    """The points per source of a LeRobot dataset directory: its ``source`` column, else one default source;
    ``foreign``: of that env (info.json names none: ``--env``)."""
    path = Path(path)
    _info(path, foreign)
    d, q = widths(foreign)
    dwl = _dwl(path)
    spec = env_spec(dwl.get("env_spec"))
    check_env_name(spec.get("id") if spec else None, path / "meta" / "dwl.json", "env_spec id", "LeRobot datasets",
                   foreign)
    table = _frames(path)
    names = set(table.column_names)
    for key in ("episode_index", STATE, ACTION):
        if key not in names:
            raise InputError(f"{path}: the data files have no column '{key}'; expected a LeRobot v3.0 dataset.")
    obs = _matrix(path, table, EXACT_STATE if EXACT_STATE in names else STATE, d)
    act = _matrix(path, table, EXACT_ACTION if EXACT_ACTION in names else ACTION, q)
    episode = np.asarray(table.column("episode_index").to_numpy(), dtype=np.int64)
    source = table.column("source").to_pylist() if "source" in names else [None] * len(episode)
    kind = table.column("kind").to_pylist() if "kind" in names else [None] * len(episode)
    kinds = source_kinds(dwl.get("sources"))
    groups = SourceGroups(kinds)
    key = [(int(e), s) for e, s in zip(episode.tolist(), source)]
    start = 0
    for i in range(1, len(key) + 1):
        if i == len(key) or key[i] != key[start]:
            name = key[start][1]
            groups.add(name, (kinds.get(name) if name else None) or kind[start], obs[start:i], act[start:i])
            start = i
    return groups.imported(path, NAME, "frames", "source column" if "source" in names else "episodes")


def recorded_env(path: Path, *, track: bool = True,
                 robot: bool = True) -> tuple[TrackConfig | None, RobotConfig | None] | None:
    """The (track, robot) meta/dwl.json's ``env_spec`` records, or None."""
    try:
        spec = env_spec(_dwl(Path(path)).get("env_spec"))
    except InputError:
        return None  # read names the problem
    return env_from_spec(spec, Path(path) / "meta" / "dwl.json", "env_spec", track=track, robot=robot)


def recorded_env_id(path: Path) -> NamedEnv | None:
    """The env meta/dwl.json's ``env_spec`` names (dwl's own exports; LeRobot's info.json names none), or None."""
    try:
        spec = env_spec(_dwl(Path(path)).get("env_spec"))
    except InputError:
        return None  # read names the problem
    return named_env(spec, Path(path) / "meta" / "dwl.json", "env_spec id", "id", "kwargs")
