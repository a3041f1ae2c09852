"""Advice (paper §IV-B): confirmed stretches become C data; advised stretches, their actions
corrected by an operator (c_v = ADVICE_STEP v_max, c_w = ADVICE_STEP omega_max, clipped), A data:
turn more/less/none |omega| + c_w / - c_w / toward 0 by 2 c_w; speed more/less/none v + c_v / - c_v /
toward the executed speed; curve more/less: turn more and v - c_v / 2, turn less and v + c_v / 2.
File-supplied advice is a JSON list ``[{"run": 2, "start": 0, "end": 120, "confirm": true},
{"run": 2, "start": 150, "end": 200, "operator": "curve", "direction": "less"}]`` (end exclusive).

Any domain (obs (k, d), act (k, q)): :func:`confirm_run` confirms a whole successful run; :func:`relabel` corrects
stretches by a teacher's own actions on the run's states, as DAgger does (the operator :data:`RELABEL`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Literal, Optional, Sequence

import numpy as np

from dwl_cli.core.models import RobotConfig, TeacherProfile
from dwl_cli.core.spaces import clip_action
from dwl_cli.core.teachers import ScriptedTeacher, press_keys
from dwl_cli.core.track import Track, wrap_angle
from dwl_cli.core.types import Episode
from dwl_cli.errors import InputError

ADVICE_STEP = 0.25  # correction bound, as a fraction of the action range
OPERATORS: dict[str, tuple[str, ...]] = {
    "turn": ("less", "more", "none"),
    "speed": ("less", "more", "none"),
    "curve": ("less", "more"),
}
KINDS = ("confirm", "advice")
RELABEL = "relabel"
"""The operator of a stretch whose corrected actions are a teacher's, carried by the stretch."""
_VALID = "; ".join(f"{op}: {', '.join(dirs)}" for op, dirs in OPERATORS.items())


def check_operator(operator: object, direction: object) -> None:
    if operator not in OPERATORS or direction not in OPERATORS[operator]:  # type: ignore[index]
        raise InputError(
            f"unknown advice operator '{operator}' with direction '{direction}': expected one of ({_VALID})."
        )


# ---------------------------------------------------------------- operators
def _turn(omega: np.ndarray, direction: str, c_w: float) -> np.ndarray:
    mag = np.abs(omega)
    if direction == "more":
        mean_sign = np.sign(omega.mean()) if omega.size else 0.0
        return omega + np.where(omega != 0, np.sign(omega), mean_sign) * c_w
    shrink = np.minimum(c_w if direction == "less" else 2 * c_w, mag)
    return omega - np.sign(omega) * shrink


def apply_operator(
    operator: str, direction: str, act: np.ndarray, speed: np.ndarray, robot: RobotConfig, step: float = ADVICE_STEP
) -> np.ndarray:
    """Corrected actions (k, 2), within the action bounds, of executed act (k, 2) at speeds (k,) (module table)."""
    check_operator(operator, direction)
    act = np.asarray(act, dtype=float)
    c_v, c_w = step * robot.v_max, step * robot.omega_max
    v, w = act[:, 0], act[:, 1]
    if operator == "turn":
        w = _turn(w, direction, c_w)
    elif operator == "speed":
        if direction == "none":
            v = v + np.clip(np.asarray(speed, dtype=float) - v, -c_v, c_v)
        else:
            v = v + (c_v if direction == "more" else -c_v)
    else:  # curve: tighter turns slower, wider turns faster
        w = _turn(w, direction, c_w)
        v = v + (-0.5 * c_v if direction == "more" else 0.5 * c_v)
    return clip_action(np.column_stack([v, w]), robot)


# ---------------------------------------------------------------- feedback
@dataclass(frozen=True)
class Stretch:
    """Steps ``start <= t < end`` of one execution, confirmed or advised; ``entry``: the advice file's
    1-based entry it came from (messages only), None for a scripted advisor's.  A :data:`RELABEL` stretch
    (no direction) carries its corrected ``actions`` (end - start, q), read-only and not compared."""

    start: int
    end: int
    kind: Literal["confirm", "advice"]
    operator: Optional[str] = None
    direction: Optional[str] = None
    entry: Optional[int] = field(default=None, compare=False)
    actions: Optional[np.ndarray] = field(default=None, compare=False, repr=False)

    def __post_init__(self) -> None:
        if not 0 <= self.start < self.end:
            raise InputError(f"stretch {self.start}-{self.end}: expected 0 <= start < end.")
        if self.kind not in KINDS:
            raise InputError(f"stretch kind '{self.kind}': expected one of {', '.join(KINDS)}.")
        if self.kind == "advice" and self.operator == RELABEL:
            self._check_actions()
            return
        if self.actions is not None:
            raise InputError(f"stretch {self.start}-{self.end}: only a {RELABEL} stretch carries actions.")
        if self.kind == "advice":
            check_operator(self.operator, self.direction)
        elif self.operator is not None or self.direction is not None:
            raise InputError(f"stretch {self.start}-{self.end}: a confirmation takes no operator or direction.")

    def _check_actions(self) -> None:
        where = f"{RELABEL} stretch {self.start}-{self.end}"
        if self.direction is not None:
            raise InputError(f"{where}: takes no direction, got '{self.direction}'.")
        if self.actions is None:
            raise InputError(f"{where}: expected its actions ({self.end - self.start}, q), got none.")
        a = np.array(self.actions, dtype=float)
        if a.ndim != 2 or a.shape[0] != self.end - self.start or not np.isfinite(a).all():
            raise InputError(f"{where}: expected finite actions ({self.end - self.start}, q), got shape {a.shape}.")
        a.setflags(write=False)
        object.__setattr__(self, "actions", a)


Data = tuple[np.ndarray, np.ndarray, np.ndarray]


@dataclass(frozen=True)
class Feedback:
    """The teacher's feedback on one execution: non-overlapping stretches, kept sorted by start."""

    stretches: tuple[Stretch, ...] = ()

    def __post_init__(self) -> None:
        s = tuple(sorted(self.stretches, key=lambda x: x.start))
        for a, b in zip(s, s[1:]):
            if b.start < a.end:
                raise InputError(f"stretches {a.start}-{a.end} and {b.start}-{b.end} overlap: expected disjoint stretches.")
        object.__setattr__(self, "stretches", s)

    def data(self, obs: np.ndarray, act: np.ndarray, speed: np.ndarray, robot: RobotConfig | None) -> tuple[Data, Data]:
        """The new C and A data of obs (k, d), act (k, q), speed (k,):
        ``((obs_C (n, d), act_C (n, q), steps_C (n,) int64), (obs_A, act_A, steps_A))``, A corrected by its
        operator (the racetrack's need ``robot``) or, for :data:`RELABEL`, the stretch's own actions."""
        k, q = act.shape
        out: dict[str, tuple[list[np.ndarray], list[np.ndarray]]] = {kind: ([], []) for kind in KINDS}
        for s in self.stretches:
            if s.end > k:
                raise InputError(f"stretch {s.start}-{s.end} is past the end of the execution ({k} steps).")
            a = act[s.start : s.end]
            if s.actions is not None:
                if s.actions.shape[1] != q:
                    raise InputError(f"{RELABEL} stretch {s.start}-{s.end}: its actions have {s.actions.shape[1]} "
                                     f"dimensions, the execution's {q}.")
                a = s.actions.copy()
            elif s.kind == "advice":
                if robot is None:
                    raise InputError(f"stretch {s.start}-{s.end}: the {s.operator} operator is the racetrack's and "
                                     "needs its robot; on another domain use relabel.")
                a = apply_operator(s.operator, s.direction, a, speed[s.start : s.end], robot)  # type: ignore[arg-type]
            out[s.kind][0].append(np.arange(s.start, s.end))
            out[s.kind][1].append(a)

        def pack(steps: list[np.ndarray], acts: list[np.ndarray]) -> Data:
            t = np.concatenate(steps) if steps else np.zeros(0, dtype=np.int64)
            return obs[t].copy(), (np.concatenate(acts) if acts else np.zeros((0, q))), t.astype(np.int64)

        return pack(*out["confirm"]), pack(*out["advice"])


# ---------------------------------------------------------------- any domain
def confirm_run(ep: Episode, min_reward: float | None = None) -> Feedback:
    """The whole run (0, k) confirmed if it succeeded, or if its reward in [0, 1] is at least ``min_reward``;
    else no feedback."""
    good = ep.outcome == "success" or (min_reward is not None and ep.reward >= min_reward)
    return Feedback((Stretch(0, ep.steps, "confirm"),) if good and ep.steps else ())


def relabel(ep: Episode, teacher: Callable[[np.ndarray], np.ndarray],
            spans: Sequence[tuple[int, int]] | None = None) -> Feedback:
    """The run's states on ``spans`` [(start, end), ...] (default all its steps) relabelled by ``teacher``,
    obs (d,) -> action (q,): one :data:`RELABEL` stretch per span, its actions (end - start, q) the teacher's."""
    k, q = ep.act.shape
    spans = [(0, k)] if spans is None and k else list(spans or [])
    stretches = []
    for a, b in spans:
        if b > k:
            raise InputError(f"relabel span {a}-{b} is past the end of the execution ({k} steps).")
        acts = [np.asarray(teacher(ep.obs[t]), dtype=float).reshape(-1) for t in range(a, b)]
        if any(x.shape != (q,) for x in acts):
            bad = next(x for x in acts if x.shape != (q,))
            raise InputError(f"relabel: the teacher returned an action of shape {bad.shape}; expected ({q},), "
                             "the domain's action dimension.")
        stretches.append(Stretch(int(a), int(b), "advice", RELABEL, actions=np.array(acts).reshape(b - a, q)))
    return Feedback(tuple(stretches))


# ---------------------------------------------------------------- scripted advisor
def judge_actions(pose: np.ndarray, speed: np.ndarray, track: Track, robot: RobotConfig, judge: TeacherProfile) -> np.ndarray:
    """The judge's key-press set-points (k, 2) along poses (k, 3) at speeds (k,): its keyboard moving
    from rest toward ``ScriptedTeacher.desired`` of each true state (no delay, no noise)."""
    teacher = ScriptedTeacher(judge, track, robot, rngs=[])
    loc = track.locate(pose[:, 0], pose[:, 1])
    want = teacher.desired(loc.progress, loc.lateral, wrap_angle(pose[:, 2] - loc.tangent), np.asarray(speed, float))
    out, sp = np.empty_like(want), np.zeros((1, 2))
    for t in range(want.shape[0]):
        if t % teacher.interval == 0:
            sp, _ = press_keys(sp, want[t : t + 1], judge, robot)
        out[t] = sp[0]
    return out


def _runs(mask: np.ndarray, min_len: int) -> list[tuple[int, int]]:
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2]) if b - a >= min_len]


def _merge(spans: list[tuple[int, int]]) -> list[tuple[int, int]]:
    out: list[tuple[int, int]] = []
    for a, b in sorted(spans):
        if out and a <= out[-1][1]:
            out[-1] = (out[-1][0], max(out[-1][1], b))
        else:
            out.append((a, b))
    return out


# A turn-rate difference counts half as much as a speed difference (each relative to its
# range): the judge's turn rate carries its own feedback gains, which a learner need not share.
_TOL_SCALE = np.array([1.0, 2.0])
_SPEEDING = {("speed", "more"), ("curve", "less")}


def _best_operator(
    act: np.ndarray, speed: np.ndarray, target: np.ndarray, robot: RobotConfig, exclude: set[tuple[str, str]] = set()
) -> tuple[str, str] | None:
    """The (operator, direction) not in ``exclude`` whose correction of act (k, 2) comes closest to
    target (k, 2), or None if none improves."""
    scale = np.array([robot.v_max, robot.omega_max])

    def err(a: np.ndarray) -> float:
        return float(np.mean(np.sum(((a - target) / scale) ** 2, axis=1)))

    best, best_err = None, err(act)
    for op, dirs in OPERATORS.items():
        for d in dirs:
            if (op, d) in exclude:
                continue
            e = err(apply_operator(op, d, act, speed, robot))
            if e < best_err:
                best, best_err = (op, d), e
    return best


@dataclass(frozen=True)
class Tolerances:

    good_tol: float = 0.1
    bad_tol: float = 0.12
    min_len: int = 10
    fail_window: int = 45
    confirm_min: float = 0.25


def scripted_advice(ep: Episode, track: Track, robot: RobotConfig, judge: TeacherProfile,
                    tol: Tolerances = Tolerances()) -> Feedback:
    """The scripted advisor's feedback, judged against :func:`judge_actions`: e_t = max(|v_t - v*_t| / v_max,
    |w_t - w*_t| / (2 omega_max)); runs of e_t > bad_tol (and a failure's last fail_window steps) advised
    by the closest operator; runs of e_t <= good_tol confirmed in a success good on >= confirm_min of it."""
    obs, act, pose, speed, outcome = ep.obs, ep.act, ep.pose, ep.speed, ep.outcome
    good_tol, bad_tol, min_len = tol.good_tol, tol.bad_tol, tol.min_len
    fail_window, confirm_min = tol.fail_window, tol.confirm_min
    if not 0 <= good_tol <= bad_tol:
        raise InputError(f"advisor tolerances: expected 0 <= good_tol <= bad_tol, got {good_tol} and {bad_tol}.")
    if min_len < 1 or fail_window < 0:
        raise InputError(f"advisor: expected min_len >= 1 and fail_window >= 0, got {min_len} and {fail_window}.")
    k = act.shape[0]
    if not obs.shape[0] == pose.shape[0] == speed.shape[0] == k:
        raise InputError(f"advisor: obs, act, pose and speed must have the same number of steps ({k}).")
    target = judge_actions(pose, speed, track, robot, judge)
    e = np.max(np.abs(act - target) / (np.array([robot.v_max, robot.omega_max]) * _TOL_SCALE), axis=1)
    bad = _runs(e > bad_tol, min_len)
    if outcome == "out_of_bounds" and k and fail_window:
        bad = _merge(bad + [(max(0, k - fail_window), k)])
    if outcome == "success" and not bad and np.mean(e <= good_tol) >= 0.95:
        return Feedback(())
    stretches = []
    for a, b in bad:
        crash = outcome == "out_of_bounds" and b == k
        best = _best_operator(act[a:b], speed[a:b], target[a:b], robot, _SPEEDING if crash else set())
        if best is not None:
            stretches.append(Stretch(a, b, "advice", *best))
    if outcome == "success" and np.mean(e <= good_tol) >= confirm_min:
        stretches += [Stretch(a, b, "confirm") for a, b in _runs(e <= good_tol, min_len)]
    return Feedback(tuple(stretches))


