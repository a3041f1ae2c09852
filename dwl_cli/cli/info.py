"""`dwl info`: a store's summary as text or JSON (over :mod:`dwl_cli.app.info`)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from dwl_cli.app.settings import InfoSettings
from dwl_cli.cli.common import WRAP, JsonOpt, QuietOpt, StoreOpt, print_table, stdout_console, takes


def _env(e: dict, h: float) -> None:
    out, rule = stdout_console(), e["success"] or {}
    success = "info['is_success']" if rule.get("by") == "is_success" else f"return >= {rule.get('threshold')}"
    out.print(f"env {e['env_id']} {json.dumps(e['kwargs'])}: observation ({e['observation_dim']},), action "
              f"({e['action_dim']},), {e['max_steps']} steps; success {success}; returns {e['reward_bounds']} "
              f"-> reward [0, 1]; observations scaled: {e['scaling']}; bandwidth {h:.4g}", markup=False)
    if e["weak"]:
        out.print(f"the kernel is weak here: its CV error at h {h:.4g} is {e['cv_at_h']:.4g}, not well below the "
                  f"actions' variance {e['action_variance']:.4g} (more data per dimension, or fewer dimensions, helps)",
                  markup=False)
    elif e["cv_at_h"] is not None:
        out.print(f"kernel: CV error at h {e['cv_at_h']:.4g}, actions' variance {e['action_variance']:.4g}", markup=False)


@takes(InfoSettings, {}, store=(Path, StoreOpt), as_json=(bool, JsonOpt), quiet=(bool, QuietOpt))
def command(settings: InfoSettings, store: Path, as_json: bool, quiet: bool) -> None:
    """Summarise a store: track, sources with point counts, log-weights and normalized weights, runs."""
    del quiet  # no progress to hide; taken so that scripts can pass -q to every command
    from dwl_cli.app.info import info  # lazy: start-up time

    s = info(store, settings)
    if as_json:
        sys.stdout.write(json.dumps(s) + "\n")
        return
    out = stdout_console()
    t = s["track"]
    runs = ", ".join(f"{k} {v}" for k, v in s["runs"].items() if k != "total") or "none"
    out.print(f"[bold]{s['store']}[/bold]  schema {s['schema_version']}, created by dwl {s['dwl_version']}, last written by dwl {s['written_by']}")
    if t is not None:
        out.print(f"track {t['name']}: {t['length_m']:.3f} m, width {t['width_m']} m; bandwidth {s['policy']['bandwidth']:.4g}")
    else:
        _env(s["env"], s["policy"]["bandwidth"])
    out.print(f"bandwidth chosen: {s['policy']['selection']['text']}", markup=False)
    out.print(f"runs: {s['runs']['total']} ({runs})")
    if s["learning"]:
        out.print(f"weights last adapted: {s['learning']['text']}", markup=False)
    print_table("sources", ["Source", "Kind", "Points", "Share", "log w", "Weight", "Description"],
                [[src["name"], src["kind"], str(src["points"]), f"{src['share']:.2f}", f"{src['log_weight']:.3f}",
                  f"{src['weight']:.3f}", src["description"]] for src in s["sources"]],
                ["name", "name", "number", "number", "number", "number", WRAP])
    for w in s["weights_records"]:
        weights = ", ".join(f"{n} {v:.3f}" for n, v in w["weights"].items())
        out.print(f"weights record {w['record']}: {w['method']}{' (oracle)' if w['oracle'] else ''}: {weights} "
                  f"(after run {w['after_run']}; `dwl evaluate --weights {w['record']}`)", markup=False)
