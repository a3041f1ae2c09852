"""`dwl advise`: a person's advice file (or the scripted advisor) applied to a stored practice run."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dwl_cli import store
from dwl_cli.app.common import check_source_name
from dwl_cli.app.practice import (
    PracticeRow,
    check_kind,
    commit_feedback,
    practice_row,
)
from dwl_cli.core.advice import Feedback
from dwl_cli.core.advisors import make_advisor
from dwl_cli.core.practice import Update, feedback_data, incorporate
from dwl_cli.core.track import Track
from dwl_cli.errors import InputError
from dwl_cli.io.advice import check_against_run, load_advice, stretch_json
from dwl_cli.io.loaders import load_profile


def advise(
    path: Path,
    *,
    run_id: int,
    advice_file: Path | None = None,
    judge: str = "expert",
    confirm_source: str = "C",
    advice_source: str = "A",
    lock_timeout: float = 30.0,
) -> PracticeRow:
    """Apply a person's advice file (or the scripted advisor) to stored practice run ``run_id``.

    Adds the resulting C and A data; the weights were already adapted when the
    run was practised, so only sources entering the data get a weight.
    """
    check_source_name(confirm_source, "--confirm-source")
    check_source_name(advice_source, "--advice-source")
    s0 = store.read_summary(path)
    check_kind(s0, confirm_source, "confirmation", "--confirm-source")
    check_kind(s0, advice_source, "advice", "--advice-source")
    stretches = load_advice(Path(advice_file), run_id)[run_id] if advice_file is not None else None
    judge_profile = load_profile(judge) if advice_file is None else None
    kinds = {confirm_source: "confirmation", advice_source: "advice"}
    with store.transaction(path, lock_timeout=lock_timeout) as tx:
        trace = tx.run(run_id)
        if trace.kind != "practice":
            raise InputError(f"--run: run {run_id} is a {trace.kind} run; advice applies to the learner's practice runs.")
        done = [r for r in tx.records("feedback") if r["run"] == run_id and r["stretches"]]
        if done:
            raise InputError(f"--run: run {run_id} already has feedback ({len(done[0]['stretches'])} stretches); advising it again would add its data twice.")
        ep = trace.episode
        s = tx.summary
        if stretches is not None:
            check_against_run(stretches, run_id, ep.steps, Path(advice_file))
            feedback = Feedback(tuple(stretches))
        else:
            feedback = make_advisor("scripted", judge_profile).feedback(ep, Track(s.track), s.robot)
        new_data = feedback_data(feedback, ep, s.robot, confirm_source, advice_source)
        points = tx.points()
        names = s.source_names
        lw = np.array([s.log_weights[n] for n in names])
        weights, _ = incorporate(names, lw, points, new_data, kinds, Update())
        new_points = commit_feedback(tx, run_id, new_data, kinds, weights)
        tx.put_record("feedback", {"run": run_id, "advisor": "file" if advice_file else "scripted", "stretches": [stretch_json(x) for x in feedback.stretches]})
        return practice_row(tx, run_id, ep, new_points)
