"""Shard files: `--shard I/N` runs items ``k % N == I`` (runs, repeats or seeds) and writes one instead of the
store; `dwl merge` combines them (README, "Many seeds, many cores, a cluster").  A shard file is JSON::

    {"format": "dwl-shard", "version": 1, "kind": "evaluation" | "relearn" | "reproduce",
     "shard": [I, N], "fingerprint": "<sha256 of the store's identity and the params>", "params": {...}, "results": ...}

A shard's identity is the SHA-256 of that JSON with sorted keys (``ShardFile.sha256``; the bytes :func:`write`
writes).  A merged store record keeps its shards' digests as ``shards``: merging the same shards again is recognized.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from dwl_cli import cancel
from dwl_cli.core.models import to_json
from dwl_cli.core.sim import MAX_RUNS
from dwl_cli.core.values import listing
from dwl_cli.errors import InputError
from dwl_cli.files.fs import publish, read_input
from dwl_cli.files.loaders import parser_limit

FORMAT, VERSION = "dwl-shard", 1
KINDS = ("evaluation", "relearn", "reproduce")
NONE = "none"  # --shard none: no sharding, whatever the Slurm environment says
ITEMS = {"evaluation": "runs", "relearn": "repeats", "reproduce": "seeds"}


@dataclass(frozen=True)
class Shard:
    """Shard ``index`` of ``count`` (0 <= index < count)."""

    index: int
    count: int

    def take(self, items: Sequence[Any], what: str) -> list[Any]:
        """The items at positions ``k % count == index``; refuses a shard that would get none."""
        if self.count > len(items):
            raise InputError(f"--shard {self.label}: {self.count} shards for {len(items)} {what} would leave "
                             f"some empty; use at most {len(items)} shards.")
        return [x for k, x in enumerate(items) if k % self.count == self.index]

    @property
    def label(self) -> str:
        return f"{self.index}/{self.count}"

    @property
    def tag(self) -> str:
        return f"shard-{self.index}-of-{self.count}"


def parse(text: str, option: str = "--shard") -> Shard:
    """``"I/N"`` as a :class:`Shard`."""
    parts = str(text).strip().split("/")
    try:
        index, count = (int(p) for p in parts) if len(parts) == 2 else (None, None)
    except ValueError:
        index = count = None
    if index is None or count is None or count < 1 or not 0 <= index < count:
        raise InputError(f"{option}: expected I/N with 0 <= I < N (e.g. 0/4 is the first of 4 shards), got '{text}'.")
    return Shard(index, count)


def resolve(text: str | None, environ: Mapping[str, str] = os.environ) -> Shard | None:
    """The shard from ``--shard``, else from a Slurm job array's environment, else None; ``none``: None."""
    if text == NONE:
        return None
    if text is not None:
        return parse(text)
    task, count = environ.get("SLURM_ARRAY_TASK_ID"), environ.get("SLURM_ARRAY_TASK_COUNT")
    if task is None or count is None:
        return None
    where = "SLURM_ARRAY_TASK_ID/SLURM_ARRAY_TASK_COUNT"
    try:
        first, step = int(environ.get("SLURM_ARRAY_TASK_MIN", "0")), int(environ.get("SLURM_ARRAY_TASK_STEP", "1"))
        index = (int(task) - first) // max(step, 1)
    except ValueError:
        raise InputError(f"{where}: expected whole numbers, got '{task}' and '{count}'; "
                         "give --shard I/N instead.") from None
    return parse(f"{index}/{count}", where)


def default_out(base: Path, shard: Shard) -> Path:
    """``<store>.shard-I-of-N.json`` beside the store directory ``base``."""
    base = base if base.name else base.resolve()
    return base.with_name(f"{base.name}.{shard.tag}.json")


def check_out(out: Path, option: str = "--shard-out") -> Path:
    """Refuse to overwrite a shard file or to write into a missing directory."""
    out = Path(out)
    if os.path.lexists(out):
        raise InputError(f"{option}: {out} exists already; a shard file is never overwritten. Remove it or pick another --shard-out.")
    if not out.parent.is_dir():
        raise InputError(f"{option}: directory {out.parent} does not exist; create it or pick another --shard-out.")
    return out


# ---------------------------------------------------------------- fingerprint
def store_identity(summary: Any, points: Mapping[str, tuple[np.ndarray, np.ndarray]]) -> dict:
    """What makes a store the same experiment: configs, sources with point counts and digest, log-weights."""
    digest = hashlib.sha256()
    for name in sorted(points):
        for a in points[name]:
            digest.update(name.encode() + np.ascontiguousarray(a, dtype=float).tobytes())
    return {"track": to_json(summary.track), "robot": to_json(summary.robot), "policy": to_json(summary.policy),
            "sources": [[s.name, s.kind, s.n_points] for s in summary.sources], "points_sha256": digest.hexdigest(),
            "log_weights": summary.log_weights}


def fingerprint(kind: str, identity: dict, params: dict) -> str:
    text = json.dumps({"kind": kind, "experiment": identity, "params": params}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


def write(out: Path, kind: str, shard: Shard, identity: dict, params: dict, results: Any) -> dict:
    """Write the shard file atomically; returns what the CLI prints."""
    out = check_out(out)
    doc = {"format": FORMAT, "version": VERSION, "kind": kind, "shard": [shard.index, shard.count],
           "fingerprint": fingerprint(kind, identity, params), "params": params, "results": results}
    text = json.dumps(doc, sort_keys=True, allow_nan=False)
    with cancel.held():  # a Ctrl-C meanwhile says the file is there only once it is
        publish(out, text.encode(), "the shard file")  # temp file, fsync, rename; an OSError is one WorkError line
        cancel.saying(lambda n: f"the shard file {out} was written")
    return {"shard_file": str(out), "kind": kind, "shard": [shard.index, shard.count],
            "fingerprint": doc["fingerprint"], ITEMS[kind]: _items(kind, results)}


def _items(kind: str, results: Any) -> list[int]:
    if kind == "evaluation":
        return [r["run"] for r in results[0]["per_run"]] if results else []
    if kind == "relearn":
        return list(results["repeats"])
    return [r["seed"] for r in results]


# ---------------------------------------------------------------- reading and checking
@dataclass(frozen=True)
class ShardFile:
    path: Path
    kind: str
    shard: Shard
    fingerprint: str
    params: dict
    results: Any
    sha256: str  # of the document's JSON with sorted keys (as written), whatever the file's layout


def _bad(path: Path, what: str) -> InputError:
    return InputError(f"{path}: not a complete dwl shard file ({what}); expected a file written by "
                      "`dwl evaluate|relearn-weights|reproduce --shard I/N`. Re-run that shard.")


def read(path: Path) -> ShardFile:
    """One shard file, refusing anything that is not a well-formed shard."""
    path = Path(path)
    try:
        doc = json.loads(read_input(path, "a dwl shard file").decode("utf-8"))
    except FileNotFoundError:
        raise InputError(f"{path}: no such shard file; give the files the sharded runs wrote.") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise _bad(path, f"not JSON: {err}") from None
    except (RecursionError, ValueError) as err:
        if (why := parser_limit(err)) is None:
            raise
        raise _bad(path, f"it {why}") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise _bad(path, f"'format' is not '{FORMAT}'")
    if doc.get("version") != VERSION:
        raise _bad(path, f"shard version {doc.get('version')!r}, this dwl reads version {VERSION}")
    kind, sh = doc.get("kind"), doc.get("shard")
    if kind not in KINDS:
        raise _bad(path, f"'kind' {kind!r} is not one of {', '.join(KINDS)}")
    if not (isinstance(sh, list) and len(sh) == 2 and all(type(x) is int for x in sh) and 0 <= sh[0] < sh[1]):
        raise _bad(path, f"'shard' {sh!r} is not [I, N] with 0 <= I < N")
    if not isinstance(doc.get("fingerprint"), str) or not isinstance(doc.get("params"), dict) or "results" not in doc:
        raise _bad(path, "'fingerprint', 'params' or 'results' missing")
    sha = hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()  # = the written bytes' digest
    f = ShardFile(path, kind, Shard(*sh), doc["fingerprint"], doc["params"], doc["results"], sha)
    if kind == "reproduce" and fingerprint(kind, {}, f.params) != f.fingerprint:
        raise _bad(path, "its fingerprint does not match its parameters")
    try:
        _check_results(f)
    except (KeyError, TypeError, ValueError, AttributeError, IndexError) as err:
        raise _bad(path, f"results malformed: {type(err).__name__} {err}") from None
    return f


def _count(p: dict, key: str) -> int:
    n = int(p[key])
    if not 1 <= n <= MAX_RUNS:
        raise ValueError(f"'{key}' is {n}, expected 1 to {MAX_RUNS}")
    return n


def _check_results(f: ShardFile) -> None:
    p, res = f.params, f.results
    if f.kind == "evaluation":
        mine = f.shard.take(range(_count(p, "runs")), "runs")
        if [(c["name"], c["sources"], c["weights"]) for c in res] != [(c["name"], c["sources"], c["weights"]) for c in p["conditions"]]:
            raise ValueError("conditions differ from the parameters")
        for c in res:
            if [r["run"] for r in c["per_run"]] != mine:
                raise ValueError(f"condition {c['name']!r} has runs other than {listing(mine)}")
            for r in c["per_run"]:
                if not isinstance(r["outcome"], str) or not all(isinstance(r[k], (int, float))
                                                                for k in ("distance", "mean_speed", "reward")):
                    raise ValueError(f"run {r['run']} of {c['name']!r} lacks its outcome or numbers")
    elif f.kind == "relearn":
        mine = f.shard.take(range(_count(p, "repeats")), "repeats")
        if list(res["repeats"]) != mine:
            raise ValueError(f"repeats other than {listing(mine)}")
        m, runs = len(res["sources"]), _count(p, "runs")
        for fw, rw, tr in zip(res["final_weights"], res["rewards"], res["trajectory"], strict=True):
            if len(fw) != m or len(rw) != runs or len(tr) != runs + 1 or any(len(t) != m for t in tr):
                raise ValueError("a repeat's weights, rewards or trajectory has the wrong length")
        if len(res["final_weights"]) != len(mine):
            raise ValueError("one result per repeat expected")
    else:
        seeds = list(range(int(p["seed"]), int(p["seed"]) + _count(p, "seeds")))
        mine = f.shard.take(seeds, "seeds")
        if [r["seed"] for r in res] != mine:
            raise ValueError(f"seeds other than {listing(mine)}")
        scenarios = [x.strip() for x in str(p["settings"].get("scenario", "paper")).split(",")]
        paper = ("paper" in scenarios or "all" in scenarios) and "env" not in p["settings"]  # --env: all but paper
        for r in res:
            if paper and not all(isinstance(x, list) for x in (r["claims"], r["practice"], r["evaluation"]["conditions"],
                                                               r["relearn"]["sources"])):
                raise ValueError(f"seed {r['seed']} lacks its claims, practice, evaluation or relearning")
            if not all(isinstance(x["rules"], dict) for x in r.get("scenarios", {}).values()):
                raise ValueError(f"seed {r['seed']} lacks its scenarios' rules")


def check_set(files: Sequence[ShardFile]) -> None:
    """Refuse mixed kinds or counts, different experiments, duplicate or missing shards."""
    first = files[0]
    for f in files[1:]:
        if f.kind != first.kind:
            raise InputError(f"{first.path} is a shard of kind {first.kind} but {f.path} is of kind {f.kind}; "
                             "merge one experiment's shards at a time.")
        if f.shard.count != first.shard.count:
            raise InputError(f"{first.path} is shard {first.shard.label} but {f.path} is {f.shard.label}; "
                             "all shards must come from the same --shard I/N split.")
        if f.fingerprint != first.fingerprint:
            raise InputError(f"{first.path} and {f.path} are shards of different experiments (their fingerprints "
                             "differ: another store, data, weights or parameters); merge shards of one run only.")
    seen: dict[int, Path] = {}
    for f in files:
        if f.shard.index in seen:
            same = Path(seen[f.shard.index]).resolve() == Path(f.path).resolve()
            raise InputError(f"{f.path} is given twice; give each shard once." if same else
                             f"{seen[f.shard.index]} and {f.path} are both shard {f.shard.label}; keep one of them.")
        seen[f.shard.index] = f.path
    n = first.shard.count
    missing = [i for i in range(n) if i not in seen]
    if missing:
        raise InputError(f"shard{'s' if len(missing) > 1 else ''} {listing(missing)} of {n} "
                         f"{'are' if len(missing) > 1 else 'is'} missing; run "
                         f"{' and '.join(f'--shard {i}/{n}' for i in missing[:3])}{' ...' if len(missing) > 3 else ''} "
                         "and merge all of them.")


