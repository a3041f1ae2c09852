"""A schema 3 store as dwl 0.1.0 (before settings.domain) made it, and what its reader read of it.

``python tests/data/store_v3.py`` with ``PYTHONPATH`` at that dwl makes ``tests/data/store-v3/`` and
``store-v3.json``; tests/test_store_domain.py reads the store with today's dwl and compares with :func:`reading`."""

from __future__ import annotations

import hashlib
import json
import shutil
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE.parent))  # tests/: helpers' SHORT_TRACK when run as a script
from helpers import SHORT_TRACK  # noqa: E402
STORE, READING = HERE / "store-v3", HERE / "store-v3.json"


def _sha(a: np.ndarray | None) -> str | None:
    return None if a is None else f"{a.dtype}{a.shape}:" + hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()


def reading(path: Path) -> dict:
    """What the store's reader gives of ``path``: its summary, points and runs (arrays by shape and SHA-256)."""
    from dwl_cli.store import snapshot

    with snapshot(path) as s:
        m = s.summary()
        out: dict = {"summary": {"schema_version": m.schema_version, "version": m.version, "created": m.created,
                                 "track": m.track.model_dump(mode="json"), "robot": m.robot.model_dump(mode="json"),
                                 "policy": m.policy.model_dump(mode="json"), "written_by": m.written_by,
                                 "sources": [list(map(str, vars(x).values())) for x in m.sources],
                                 "runs": [[str(getattr(r, k)) for k in ("run_id", "kind", "source", "driver", "seed",
                                           "run_index", "outcome", "steps", "distance", "mean_speed", "reward",
                                           "extra")] for r in m.runs]}}
        out["points"] = {n: list(map(_sha, (*s.points(n), *s.point_origins()[n]))) for n in m.source_names}
        runs = []
        for r in m.runs:
            t = s.run(r.run_id)
            e = t.episode
            runs.append([*map(_sha, (e.obs, e.act, e.pose, e.speed, e.progress, t.chosen, t.p, t.log_weights_before,
                                     t.log_weights_after)), e.outcome, e.distance, e.mean_speed, e.reward, t.kind,
                         str(t.seed), t.run_index, t.track, t.source, t.driver, list(t.source_names),
                         None if t.keys is None else list(t.keys), dict(t.extra)])
        out["runs"] = runs
        out["records"] = [s.records(k) for k in ("weights", "feedback")]
    return out


def make(path: Path) -> None:
    """The store of ``dwl demonstrate`` on a short track, a practice run with advice and a weigh."""
    import tempfile

    from typer.testing import CliRunner

    from dwl_cli.cli import app

    with tempfile.TemporaryDirectory() as d:
        (Path(d) / "short.toml").write_text(SHORT_TRACK)
        for args in (["demonstrate", "--track", Path(d) / "short.toml", "--seed", 5, "--runs", 1],
                     ["practice", "--runs", 1, "--seed", 5], ["weigh", "--method", "uniform"]):
            r = CliRunner().invoke(app, [str(a) for a in (*args, "--store", path, "-q")])
            assert r.exit_code == 0, (args, r.output, r.exception)


if __name__ == "__main__":
    shutil.rmtree(STORE, ignore_errors=True)
    make(STORE)
    READING.write_text(json.dumps(reading(STORE), indent=1, sort_keys=True) + "\n")
    sys.stdout.write(f"{STORE}: made\n")
