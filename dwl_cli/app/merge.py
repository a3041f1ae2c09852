"""`dwl merge`: combine shard files into one record of the store, or into one reproduce report."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from dwl_cli import cancel, store
from dwl_cli.cancel import NOTHING
from dwl_cli.app.common import last_run_id, settings_of
from dwl_cli.app.report import _json, report, summarize
from dwl_cli.app.settings import MergeSettings
from dwl_cli.experiments.evaluation import merge_evaluations, merge_relearn
from dwl_cli.core.weights import mean_log_weights
from dwl_cli.errors import InputError
from dwl_cli.files.fs import publish
from dwl_cli.files.shards import _bad, check_set, fingerprint, read, store_identity


# ---------------------------------------------------------------- merging
@cancel.cooperative()  # Ctrl-C never inside the commit (dwl_cli.cancel)
def merge(store_path: Path, settings: MergeSettings | None = None, /, **options: Any) -> dict:
    """Combine shard ``files``: evaluation / relearn into one record of ``store_path``; reproduce into ``out``.

    ``settings``: a :class:`MergeSettings`, or its fields as keyword ``options``.  Returns ``{"kind": ...,
    "record": ...}`` (``"summary"`` for reproduce; an old report.md and summary.json in ``out`` are replaced
    only with ``force``).  Nothing is written unless every shard is present, well-formed and of the store's
    experiment.
    """
    settings = settings_of(MergeSettings, settings, options)
    paths, out, force = settings.files, settings.out, settings.force
    if not paths:
        raise InputError("merge: give the shard files to merge, e.g. `dwl merge dwl-store.shard-*.json`.")
    files = sorted((read(p) for p in paths), key=lambda f: f.shard.index)
    check_set(files)
    kind, p = files[0].kind, files[0].params
    if kind == "reproduce":
        return {"kind": kind, **merge_shards([f.results for f in files], p, out, [f.path for f in files], force)}
    if out is not None:
        raise InputError(f"--out: only reproduce shards merge into a directory; {kind} shards merge into --store.")
    try:
        if kind == "evaluation":
            record = {"track": p["track_name"], "seed": p["seed"], "runs": p["runs"], "select": p.get("select", "step"),
                      **({"deploy": p["deploy"]} if p.get("deploy", "sampled") != "sampled" else {}),
                      "conditions": merge_evaluations([f.results for f in files]),
                      "learned_log_weights": p["learned_log_weights"],
                      **({"weights_record": p["weights_record"]} if "weights_record" in p else {})}
        else:
            base = {k: p[k] for k in ("runs", "seed", "rule", "eta", "select", "gamma") if k in p}
            record = {**merge_relearn([{**f.results, **base} for f in files]), "saved": bool(p["save"])}
    except (KeyError, TypeError, ValueError) as err:
        raise _bad(files[0].path, f"parameters malformed: {type(err).__name__} {err}") from None
    record["shards"] = [f.sha256 for f in files]

    def change(tx: store.Transaction) -> None:
        for number, k, old in tx.numbered():
            if k == kind and old.get("shards") == record["shards"]:  # merged before (a retried job): commit nothing
                raise _Merged({**old, "record": number})
        if fingerprint(kind, store_identity(tx.summary, tx.points()), p) != files[0].fingerprint:
            raise InputError(f"{files[0].path}: these shards were made from another experiment than store {store_path} "
                             "(fingerprint differs: another store, or its data, weights or configs changed since); "
                             "merge into the store the shards were run on.")
        if kind == "relearn" and record["saved"]:
            tx.set_log_weights(mean_log_weights(record["sources"], record["mean"]))
            record["after_run"] = last_run_id(tx.summary)
        record["record"] = tx.put_record(kind, record)

    cancel.saying(lambda n: f"the merged {kind} record was kept" if n else NOTHING)
    try:
        store.transaction(store_path, change, timeout=settings.lock_timeout)
    except _Merged as m:
        return {"kind": kind, "record": m.record, "already_merged": True}
    return {"kind": kind, "record": record, "already_merged": False}


class _Merged(Exception):
    """Raised in the transaction to leave the store as it is: ``record`` holds these shards already."""

    def __init__(self, record: dict) -> None:
        super().__init__(record.get("record"))
        self.record = record


def merge_shards(parts: list[list[dict]], params: dict, out: Path | None, paths: list[Path], force: bool = False) -> dict:
    """The report.md and summary.json of reproduce shards (checked by :func:`merge`) in ``out``: ``{"summary",
    "out", "already_merged"}``; when ``out`` holds these very bytes already, nothing is written."""
    parents = {Path(p).resolve().parent for p in paths}
    if out is None:
        if len(parents) > 1:
            raise InputError("--out: the shard files are in different directories; give --out DIR for the report.")
        out = Path(paths[0]).parent
    out = Path(out)
    if not out.is_dir():
        raise InputError(f"--out: {out} is not a directory; give the directory the shards ran into.")
    results = sorted((r for part in parts for r in part), key=lambda r: r["seed"])
    summary = summarize(params["settings"], results)
    rel = os.path.relpath(results[0]["dir"], out)
    files = {out / "summary.json": _json(summary).encode(),
             out / "report.md": report(summary, fig_dir="" if rel == "." else rel.replace(os.sep, "/") + "/").encode()}
    if all(_holds(p, b) for p, b in files.items()):  # merged before (a retried job): the same bytes
        return {"summary": summary, "out": out, "already_merged": True}
    taken = [p for p in (out / "report.md", out / "summary.json") if p.exists()]
    if taken and not force:
        raise InputError(f"--out: {taken[0]} exists already; merge writes a new report. "
                         "Remove it, use another --out, or pass --force to replace it.")
    for p, b in files.items():
        publish(p, b, f"the {'summary' if p.suffix == '.json' else 'report'}")  # whole or not at all; OSError: one line
    return {"summary": summary, "out": out, "already_merged": False}


def _holds(path: Path, data: bytes) -> bool:
    """Whether ``path`` is a file of exactly ``data``."""
    try:
        return path.is_file() and path.stat().st_size == len(data) and path.read_bytes() == data
    except OSError:
        return False
