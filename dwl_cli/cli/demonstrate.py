"""`dwl demonstrate`: record teacher demonstrations into the store (over :mod:`dwl_cli.app.demonstrate`)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import typer

from dwl_cli.app.settings import DemonstrateSettings
from dwl_cli.cli.common import (
    JsonOpt,
    LockOpt,
    Names,
    QuietOpt,
    SeedOpt,
    StoreOpt,
    emit_rows,
    option,
    say,
    takes,
)


def _teachers() -> tuple[str, ...]:
    from dwl_cli.app.teachers import CHOICES  # lazy: start-up time

    return CHOICES


class _TeacherNames(Names):
    """A teacher's name, ``policy:MODULE:ATTR`` or ``sb3:[ALGO:]PATH.zip`` (checked by the app when it loads it)."""

    def __call__(self, value: str) -> str:
        return value if value.startswith(("policy:", "sb3:")) else super().__call__(value)


_TEACHER = _TeacherNames(_teachers)


OPTIONS = {
    "source": option("--source", help="Source tag of the demonstration data."),
    "teacher": typer.Option(None, "--teacher", parser=_TEACHER, autocompletion=_TEACHER.complete,
                            metavar="scripted|keyboard|file|policy:MODULE:ATTR|sb3:PATH.zip",
                            help="scripted; keyboard (you drive, live in this terminal: arrow keys, space stops, q aborts); "
                                 "file (with --teacher-file); or, with --env, policy:MODULE:ATTR, a Python function "
                                 "observation (d,) -> action (q,) (shipped experts: policy:dwl_cli.envs.experts:pendulum, "
                                 ":lunar_lander, :inverted_pendulum); or sb3:[ALGO:]PATH.zip, a stable-baselines3 model's deterministic "
                                 "predict (the sb3 extra; ALGO one of PPO, A2C, SAC, TD3, DDPG, else read from the zip)."),
    "profile": option("--profile", help="Teacher profile: a name in teachers/ or a path to a TOML file (with --teacher keyboard: its press steps); with --env: noise=X,lag=N,corrupt=F grades the policy (action noise std, steps of lag, fraction of 10-step blocks of random actions)."),
    "teacher_file": option("--teacher-file", help="A teleop log (JSON Lines) to replay, or recorded (z, a) pairs (JSON Lines or CSV), a robomimic HDF5 file or a Minari dataset directory to import."),
    "runs": option("--runs", min=1, help="Number of demonstration runs."),
    "track": option("--track", help="Track: a name in tracks/ or a path (default: the store's, or paper)."),
    "seed": SeedOpt,
    "robot": option("--robot", help="Robot settings TOML, when the store is created."),
    "bandwidth": option("--bandwidth", metavar="auto|H", help="Kernel bandwidth h when the store is created: auto (default: cross-validation on the data recorded) or a number."),
    "retry_failed": option("--retry-failed", min=0, help="Redo up to this many runs that fail (kept as discarded runs, without data)."),
    "pace": option("--pace", show_default=False, help="--teacher keyboard: simulated seconds per second (default 1: real time, 30 steps a second; 0.5 for slower hands; up to 1000)."),
    "log": option("--log", help="--teacher keyboard: where the key log (a teleop JSONL file for --teacher-file) is written (default: <store>-run<ID>.teleop.jsonl beside the store)."),
    "speed_step": option("--speed-step", show_default=False, help="--teacher keyboard: m/s per up/down press (default: the profile's)."),
    "turn_step": option("--turn-step", show_default=False, help="--teacher keyboard: rad/s per left/right press (default: the profile's)."),
    "source_keys": option("--source-keys", metavar="K1,K2", help="robomimic file: the filter keys that are sources (default: all but train, valid and <key>_train/<key>_valid)."),
    "env": option("--env", metavar="ID", help="A Gymnasium env id (or module:Class of your own gymnasium.Env) to run --teacher policy:MODULE:ATTR or sb3:PATH.zip in, or that a --teacher-file was recorded in (needed where it names none); the store records it."),
    "env_kwargs": option("--env-kwargs", metavar="JSON", help="--env: its kwargs as a JSON object."),
    "success_return": option("--success-return", metavar="X", show_default=False, help="--env: a run succeeds where its return reaches X (when the env gives no info['is_success']; default the spec's reward_threshold)."),
    "return_bounds": option("--return-bounds", metavar="LO,HI", help="--env, when the store is created (required): the returns of a poor and a good run, scaling a return to a reward in [0, 1]."),
    "max_steps": option("--max-steps", min=1, show_default=False, help="--env, when the store is created: steps per run (default the spec's max_episode_steps; needed for a module:Class env without one)."),
    "lock_timeout": LockOpt,
}


@takes(DemonstrateSettings, OPTIONS, store=(Path, StoreOpt), as_json=(bool, JsonOpt), quiet=(bool, QuietOpt))
def command(settings: DemonstrateSettings, store: Path, as_json: bool, quiet: bool) -> None:
    """Record teacher demonstrations into the store (created when absent)."""
    from dwl_cli.app.demonstrate import demonstrate  # lazy: start-up time
    from dwl_cli.cli.progress import progress_bar  # lazy: start-up time

    live = settings.teacher == "keyboard"
    with progress_bar("demonstrating", quiet or live, unit="runs") as bar:  # no bar over the live screen
        rows = demonstrate(store, settings, progress=bar.progress)
    if live and not quiet:
        from dwl_cli.app.drive import default_log  # lazy: start-up time

        written = settings.log if settings.log is not None else default_log(store, rows[0].run)
        say(f"key log -> {written}; `dwl demonstrate --teacher-file {written}` replays the run.", err=True)
    if rows and hasattr(rows[0], "ret"):  # runs in a Gymnasium env: a return, no distance or speed
        title, columns = f"demonstrations -> {store}", [
            ("run", "Run"), ("source", "Source"), ("driver", "Driver"), ("outcome", "Outcome"), ("steps", "Steps"),
            ("reward", "Reward"), ("ret", "Return")]
    elif rows and all(r.outcome == "imported" for r in rows):  # points per source: no run, distance or reward
        title, columns = f"imported -> {store}", [("source", "Source"), ("driver", "From"), ("episodes", "Episodes"),
                                                  ("steps", "Steps"), ("points", "Points")]
    else:
        title, columns = f"demonstrations -> {store}", [
            ("run", "Run"), ("source", "Source"), ("driver", "Driver"), ("outcome", "Outcome"), ("steps", "Steps"),
            ("distance", "Distance m"), ("mean_speed", "Mean speed m/s"), ("reward", "Reward")]
    emit_rows([dataclasses.asdict(r) for r in rows], as_json, title, columns)
