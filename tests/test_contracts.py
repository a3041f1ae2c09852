"""The contract of every registry's entries, parametrized over the registry (as scikit-learn's
``check_estimator`` checks every estimator): an entry is covered the moment it is registered.

Registries: weight rules (``core.rules.RULES``), weighting methods (``experiments.weighing.METHODS``),
dataset formats (``formats.REGISTRY``), advisors (``core.advisors.ADVISORS``), track pieces
(``core.pieces.PIECES``), teachers of `dwl demonstrate` (``app.teachers.TEACHERS``) and commands
(``cli.COMMANDS``).
"""

from __future__ import annotations

import dataclasses
import json
import math
from importlib.util import find_spec
from pathlib import Path

import numpy as np
import pytest
import typer
from helpers import ROOT, SHORT_TRACK, copy_store, dwl

from dwl_cli import store
from dwl_cli.app.export import export_data
from dwl_cli.app.settings import DemonstrateSettings
from dwl_cli.app.teachers import CHOICES, FILE, TEACHERS, check, pick
from dwl_cli.cli import COMMANDS, app
from dwl_cli.core.advice import Feedback
from dwl_cli.core.advisors import ADVISORS, make_advisor, needs_judge
from dwl_cli.core.models import PolicyConfig, RobotConfig, TrackConfig
from dwl_cli.core.pieces import PIECES, ArcPrimitive, LinePrimitive, Straight
from dwl_cli.core.rules import RULES, RuleInput, RunOutcome, get_rule
from dwl_cli.core.selection import SourceSelection
from dwl_cli.core.teachers import demonstrate_scripted
from dwl_cli.core.domain import RacetrackDomain
from dwl_cli.core.track import Track
from dwl_cli.errors import InputError
from dwl_cli.experiments.weighing import METHODS, SourceData, WeighInput, get_method
from dwl_cli.experiments.weighing.base import all_subsets
from dwl_cli.files.loaders import load_profile, load_track, shipped_names
from dwl_cli.formats import REGISTRY, detect, read_dataset, recorded_env

ROBOT = RobotConfig()


def ok(*args) -> None:
    r = dwl(*args)
    assert r.exit_code == 0, (args, r.stdout, r.stderr, r.exception)


@pytest.fixture(scope="module")
def two_teachers(tmp_path_factory) -> Path:
    """A tiny store: one expert (T) and one sloppy (S) demonstration on the short track, h = 0.05."""
    d = tmp_path_factory.mktemp("contracts")
    (d / "short.toml").write_text(SHORT_TRACK)
    path = d / "store"
    ok("demonstrate", "--store", path, "--track", d / "short.toml", "--profile", "expert", "--source", "T",
       "--bandwidth", "0.05", "-q")
    ok("demonstrate", "--store", path, "--profile", "sloppy", "--source", "S", "--seed", "1", "-q")
    return path


@pytest.fixture(scope="module")
def advised(two_teachers: Path, tmp_path_factory) -> Path:
    """``two_teachers`` and one practice run with the scripted advisor: sources T, S, C, A."""
    path = copy_store(two_teachers, tmp_path_factory.mktemp("advised"))
    ok("practice", "--store", path, "--runs", "1", "-q")
    return path


# ---------------------------------------------------------------- weight rules
NAMES = ("T", "S", "C")
HISTORY = (RunOutcome(0.6, True, "T", (("T", 30.0, 40),)), RunOutcome(0.3, False, "S", (("S", 5.0, 20),)))


def hand_made_run(rule, m_live: int = 3) -> RuleInput:
    """Six steps over three sources (only the first ``m_live`` with data), as ``rule``'s selection draws them."""
    rng = np.random.default_rng(0)
    p = rng.uniform(0.1, 1.0, (6, 3))
    p[:, m_live:] = 0.0
    p /= p.sum(axis=1, keepdims=True)
    chosen = np.zeros(6, int) if rule.selection.per_run else np.array([0, 1, 0, 1, 1, 0]) % m_live
    credit = tuple((NAMES[i], float(np.sum(chosen == i)) * 0.8, int(np.sum(chosen == i)))
                   for i in range(m_live) if np.any(chosen == i))
    return RuleInput(chosen, p, 0.7, [o.reward for o in HISTORY], rule.eta, np.linspace(0.1, 2.0, 6), True,
                     NAMES, HISTORY, rule.selection, None, credit)


@pytest.mark.parametrize("name", list(RULES))
def test_a_rule_declares_its_name_summary_eta_and_selection(name):
    rule = get_rule(name)
    assert rule is RULES[name] and rule.name == name
    assert isinstance(rule.summary, str) and rule.summary.strip() and "\n" not in rule.summary
    assert math.isfinite(rule.eta) and rule.eta > 0
    assert isinstance(rule.selection, SourceSelection) and isinstance(rule.per_run, bool)
    assert not rule.per_run or rule.selection.per_run  # a rule that credits whole runs draws once per run


@pytest.mark.parametrize("name", list(RULES))
def test_a_rule_update_is_pure_finite_and_deterministic(name):
    rule = RULES[name]
    run = hand_made_run(rule)
    lw = np.array([0.2, -0.1, 0.0])
    kept = (lw.copy(), run.chosen.copy(), run.p.copy())
    out = rule.update(lw, run)
    assert isinstance(out, np.ndarray) and out.shape == (3,) and np.all(np.isfinite(out))
    assert not np.shares_memory(out, lw), "a new array"
    for before, after in zip(kept, (lw, run.chosen, run.p)):
        np.testing.assert_array_equal(before, after)  # the input is left as it was
    np.testing.assert_array_equal(rule.update(kept[0].copy(), hand_made_run(rule)), out)


@pytest.mark.parametrize("name", list(RULES))
def test_a_rule_leaves_a_source_without_data_without_weight(name):
    rule = RULES[name]
    out = rule.update(np.array([0.0, 0.0, -np.inf]), hand_made_run(rule, m_live=2))
    assert np.all(np.isfinite(out[:2])) and out[2] == -np.inf


@pytest.mark.parametrize("name", list(RULES))
def test_a_rule_practises_and_the_store_checks(name, two_teachers, tmp_path):
    path = copy_store(two_teachers, tmp_path)
    ok("practice", "--store", path, "--runs", "2", "--update", name, "-q")
    summary = store.read_summary(path)
    assert len(summary.runs) == 4 and all(math.isfinite(s.log_weight) for s in summary.sources)
    rule = RULES[name]
    for run in summary.runs[2:]:  # each practice run records the rule it ran with, with the rule's own defaults
        assert (run.extra["rule"], run.extra["eta"], run.extra["select"], run.extra["gamma"]) == (
            name, str(rule.eta), rule.selection.label, str(rule.selection.gamma))
        if rule.selection.per_run:  # one source drove the whole run
            chosen = store.read_run(path, run.run_id).chosen
            assert (chosen == chosen[0]).all()
    ok("check", "--store", path)  # the updates, recomputed from the stored traces, agree


# ---------------------------------------------------------------- weighting methods
SOURCES = ("T", "C", "A")
KINDS = {"T": "teacher", "C": "confirmation", "A": "advice"}


def weigh_input(method, kinds=KINDS, everything=False) -> WeighInput:
    """Three sources of 30 points each, and what ``method`` declares it needs (``everything``: all a method may
    be given, needed or not)."""
    rng = np.random.default_rng(0)
    cfg = PolicyConfig(bandwidth=0.1)
    low, high = np.asarray(cfg.obs_low), np.asarray(cfg.obs_high)
    sources = {}
    for i, n in enumerate(SOURCES):
        obs = low + rng.random((30, 5)) * (high - low)
        act = np.c_[rng.uniform(0.2, 1.0, 30), rng.uniform(-0.5, 0.5, 30) * (1 + i)]
        sources[n] = SourceData(obs, act, kinds[n], np.zeros(30, np.int64), np.arange(30))
    needs = method.needs
    subsets = all_subsets(SOURCES) if everything else method.subsets(SOURCES)
    return WeighInput(SOURCES, sources, cfg, (ROBOT.v_max, ROBOT.omega_max),
                      values={s: 0.1 * len(s) + 0.3 * ("T" in s) for s in subsets} if subsets else None,
                      singles={n: {"success_rate": 1.0 - 0.2 * i, "reward": 0.5} for i, n in enumerate(SOURCES)}
                      if everything or needs.singles else None,
                      trusted="T" if everything or needs.trusted else None)


@pytest.mark.parametrize("name", list(METHODS))
def test_a_method_gives_one_weight_per_source_summing_to_one(name):
    method = get_method(name)
    assert method is METHODS[name] and method.name == name and method.family and method.summary.strip()
    assert isinstance(method.needs.text(), str) and method.needs.text()
    out = method.fn(weigh_input(method))
    w = np.asarray(out.weights)
    assert w.shape == (3,) and np.all(np.isfinite(w)) and np.all(w >= 0) and w.sum() == pytest.approx(1.0)
    json.dumps(out.detail)  # the record keeps it
    np.testing.assert_array_equal(method.fn(weigh_input(method)).weights, w)  # deterministic
    assert method.max_sources is None or method.max_sources >= 3


@pytest.mark.parametrize("name", list(METHODS))
def test_a_method_reads_nothing_it_does_not_declare(name):
    """Given more than its Needs (a trusted source, singles, every subset's value), or without the sources' kinds
    when it does not need labels, a method gives the same weights."""
    method = METHODS[name]
    w = method.fn(weigh_input(method)).weights
    np.testing.assert_array_equal(method.fn(weigh_input(method, everything=True)).weights, w)
    if not method.needs.labels:
        unlabelled = method.fn(weigh_input(method, kinds=dict.fromkeys(SOURCES, "teacher"))).weights
        np.testing.assert_array_equal(unlabelled, w)
    assert (method.evaluation_runs(3, 10) > 0) == bool(method.subsets(SOURCES) or method.needs.singles)
    assert method.oracle == method.needs.singles


# ---------------------------------------------------------------- formats
MISSING = {"lerobot": "pyarrow"}
"""A format or file teacher -> the package of its extra, skipped where that is not installed."""


def installed(names) -> list:
    return [pytest.param(n, marks=pytest.mark.skipif(n in MISSING and find_spec(MISSING[n]) is None,
                                                      reason=f"needs {MISSING.get(n)}")) for n in names]


@pytest.mark.parametrize("name", list(REGISTRY))
def test_a_format_declares_its_names(name):
    fmt = REGISTRY[name]
    assert fmt.NAME == name and isinstance(fmt.DIRECTORY, bool)
    for text in (fmt.WHAT, fmt.LAYOUT, fmt.OUT):
        assert isinstance(text, str) and text.strip()
    assert all(isinstance(o, str) and o.isidentifier() for o in (*fmt.OPTIONS, *fmt.READ_OPTIONS))
    assert fmt.check_options() is None


@pytest.mark.parametrize("name", installed(REGISTRY))
def test_a_format_writes_sniffs_and_reads_back_a_stores_points(name, advised, tmp_path):
    fmt = REGISTRY[name]
    out = tmp_path / ("out" if fmt.DIRECTORY else "out.data")
    data = export_data(advised)
    fmt.write(out, data)
    assert out.is_dir() == fmt.DIRECTORY and fmt.sniff(out) and detect(out) == name
    imported = read_dataset(out)
    assert imported.format == name
    points = store.read_all_points(advised)
    kinds = {s.name: s.kind for s in store.read_summary(advised).sources}
    assert [s.name for s in imported.sources] == list(points) == ["T", "S", "C", "A"]
    for s in imported.sources:
        np.testing.assert_array_equal(s.obs, points[s.name][0])
        np.testing.assert_array_equal(s.act, points[s.name][1])
        assert (s.kind or "teacher") == kinds[s.name]
    track, robot = recorded_env(out)
    assert track == data.track and robot == data.robot
    with pytest.raises(InputError):
        fmt.write(out, data)  # an existing output is refused unless forced
    fmt.write(out, data, force=True)
    assert detect(out) == name


@pytest.mark.parametrize("name", installed(REGISTRY))
def test_a_format_is_not_sniffed_in_another_formats_file(name, advised, tmp_path):
    data = export_data(advised)
    for other, fmt in REGISTRY.items():
        if other != name and not (other in MISSING and find_spec(MISSING[other]) is None):
            out = tmp_path / other
            fmt.write(out, data)
            assert not REGISTRY[name].sniff(out)


# ---------------------------------------------------------------- advisors
@pytest.fixture(scope="module")
def executions(two_teachers: Path):
    """Three runs on the short track: an expert's, a sloppy and a cautious driver's."""
    track = Track(load_track(str(two_teachers.parent / "short.toml")))
    eps = [demonstrate_scripted(load_profile(p), track, ROBOT, 0, [0])[0].episode
           for p in ("expert", "sloppy", "cautious")]
    return track, eps


@pytest.mark.parametrize("name", list(ADVISORS))
def test_an_advisors_feedback_lies_within_the_execution(name, executions):
    track, eps = executions
    judge = load_profile("expert") if needs_judge(name) else None
    advisor = make_advisor(name, judge)
    assert advisor.name == name
    for ep in eps:
        fb = advisor.feedback(ep, RacetrackDomain(track, ROBOT))
        assert isinstance(fb, Feedback)
        assert all(0 <= s.start < s.end <= ep.steps for s in fb.stretches)
        assert fb == advisor.feedback(ep, RacetrackDomain(track, ROBOT))
        (obs_c, act_c, t_c), (obs_a, act_a, t_a) = fb.data(ep.obs, ep.act, ep.speed, ROBOT)
        assert len(t_c) + len(t_a) == sum(s.end - s.start for s in fb.stretches)
        assert np.all(np.isfinite(act_a))


@pytest.mark.parametrize("name", list(ADVISORS))
def test_an_advisor_practises_and_the_store_checks(name, two_teachers, tmp_path):
    path = copy_store(two_teachers, tmp_path)
    ok("practice", "--store", path, "--runs", "1", "--advisor", name, "-q")
    ok("check", "--store", path)


# ---------------------------------------------------------------- track pieces
def shipped_pieces() -> dict[str, list]:
    """Every piece of the shipped tracks, by type."""
    out: dict[str, list] = {}
    for t in shipped_names("tracks"):
        for piece in load_track(t).pieces:
            out.setdefault(piece.type, []).append(piece)
    return out


@pytest.mark.parametrize("tag", list(PIECES))
def test_a_piece_is_lines_and_arcs_and_a_track_of_it_loads(tag):
    pieces = shipped_pieces().get(tag)
    assert pieces, f"no shipped track uses the {tag} piece"
    for piece in pieces[:3]:
        assert isinstance(piece, PIECES[tag])
        prims = piece.primitives()
        assert prims and all(isinstance(p, (LinePrimitive, ArcPrimitive)) for p in prims)
        assert all(p.length > 0 for p in prims)
        assert all(p.sweep > 0 and p.sign in (1.0, -1.0) for p in prims if isinstance(p, ArcPrimitive))
        config = TrackConfig(name="one", width=0.6, pieces=[Straight(type="straight", length=1.0), piece])
        track = Track(config)
        assert track.length == pytest.approx(1.0 + sum(p.length for p in prims))
        assert track.piece_of.tolist() == [0] + [1] * len(prims)
        again = TrackConfig.model_validate(config.model_dump())
        assert again == config  # a track file round-trips it


# ---------------------------------------------------------------- teachers of `dwl demonstrate`
def teacher_file(name: str, advised: Path, d: Path) -> Path | None:
    """A file the file teacher ``name`` reads: an export in its format, else the shipped teachers/example-NAME.*."""
    if name in REGISTRY:
        REGISTRY[name].write(d / name, export_data(advised))
        return d / name
    return next(iter(sorted((ROOT / "teachers").glob(f"example-{name}.*"))), None)


@pytest.mark.parametrize("name", installed(TEACHERS))
def test_a_teacher_is_picked_by_its_name_or_by_its_file(name, advised, tmp_path):
    teacher = TEACHERS[name]
    assert teacher.name == name and teacher.named in CHOICES
    assert set(teacher.only) <= {f.name for f in dataclasses.fields(DemonstrateSettings)}
    if teacher.named != FILE:
        assert pick(DemonstrateSettings(teacher=teacher.named)) is teacher
        return
    f = teacher_file(name, advised, tmp_path)
    assert f is not None, f"the {name} teacher ships teachers/example-{name}.* or is a format's"
    assert teacher.sniff(f) and pick(DemonstrateSettings(teacher_file=f)) is teacher  # no earlier teacher takes it


@pytest.mark.parametrize("name", [n for n, t in TEACHERS.items() if t.only])
def test_a_teachers_own_options_are_refused_with_another_teacher(name, tmp_path):
    teacher = TEACHERS[name]
    other = next(c for c in CHOICES if c != teacher.named)
    for option in teacher.only:
        with pytest.raises(InputError, match=f"--{option.replace('_', '-')}: only apply with --teacher {teacher.named}"):
            check(DemonstrateSettings(teacher=other, **{option: 1}), tmp_path / "s")


@pytest.mark.parametrize("name", installed(n for n in TEACHERS if n != "keyboard"))  # keyboard drives live: test_drive
def test_a_teachers_demonstrations_make_a_store_that_checks(name, advised, tmp_path):
    teacher = TEACHERS[name]
    path = tmp_path / "store"
    if teacher.named == FILE:
        ok("demonstrate", "--store", path, "--teacher-file", teacher_file(name, advised, tmp_path), "-q")
    else:
        (tmp_path / "short.toml").write_text(SHORT_TRACK)
        ok("demonstrate", "--store", path, "--teacher", teacher.named, "--track", tmp_path / "short.toml",
           "--bandwidth", "0.05", "-q")
    assert store.read_summary(path).sources
    ok("check", "--store", path)


# ---------------------------------------------------------------- commands
COMMAND_NAMES = [name for name, _ in COMMANDS]


def test_the_registry_is_every_command():
    assert list(typer.main.get_command(app).commands) == COMMAND_NAMES


@pytest.mark.parametrize("name", COMMAND_NAMES)
def test_a_commands_help_lists_its_options(name):
    r = dwl(name, "--help", env={"COLUMNS": "200"})
    assert r.exit_code == 0, r.stderr
    params = typer.main.get_command(app).commands[name].params
    for p in params:
        if getattr(p, "hidden", False) or p.param_type_name != "option":
            continue
        assert max(p.opts, key=len) in r.stdout, (name, p.opts)
    for option in ("--quiet", "--json", "--help"):
        assert option in r.stdout, (name, option)
    assert "<bool>" not in r.stdout, "a flag shows no type"
