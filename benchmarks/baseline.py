"""A plainly written baseline of the DWL domain, for the benchmarks to compare dwl against.

    python benchmarks/baseline.py       # check that it agrees with dwl (how closely: printed)

This is the obvious implementation of the paper's learner and of DESIGN §1's simulator, written
without looking for speed: one robot and one query at a time, straightforward numpy, no batching,
no precomputed products, no cut-off.  It does the same work per step as dwl and reads nothing of
dwl's code (only the check at the bottom imports dwl, to compare numbers).

* Policy (Argall et al. 2009, Eq. 1 and Eq. 6): for each source, the Gaussian kernel of the
  scaled query z against every scaled point z_j, K_j = exp(-||z_j - z||^2 / (2 h^2)), the
  prediction sum_j K_j a_j / sum_j K_j (subtracting the largest log-kernel first, so it never
  divides 0 by 0), and the support max_j K_j; then p_i = w_i support_i / sum_k w_k support_k and
  one source sampled from p with a uniform draw.  A source's points are kept as a (5, N) array,
  one row per observation dimension, so that the squared distances sum five contiguous rows:
  the same formula on an (N, 5) array, summed along its short axis, is about 10x slower in
  numpy (measured: 43 against 720 us for the distances of 10k points), which would flatter dwl
  through a numpy pitfall rather than measure it.
* Simulator: the unicycle step (speed toward the target by at most accel dt, 5% noise on the
  executed speed and on the heading change, moving along the mean heading), three range rays
  intersected analytically with the borders (lines and circular arcs), the observation
  (lr, cr, rr, lr/rr clipped, which border the centre ray hits), and the progress along the
  centerline by projecting onto the nearest piece.

The defaults below are DESIGN §1's (the check asserts that they are dwl's RobotConfig()).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import tomllib

DT = 1 / 30
V_MAX, OMEGA_MAX, ACCEL = 1.0, 0.52, 0.6
SPEED_NOISE = TURN_NOISE = SENSOR_NOISE = 0.05
RAY_ANGLES = np.radians([45.0, 0.0, -45.0])  # left, centre, right of the heading
MAX_RANGE, RATIO_MAX = 3.0, 10.0
OBS_LOW = np.array([0.0, 0.0, 0.0, 0.0, 0.0])
OBS_HIGH = np.array([3.0, 3.0, 3.0, 10.0, 1.0])
TIME_LIMIT = 120.0


# ---------------------------------------------------------------- the track
class PlainTrack:
    """A track file's centerline (straights and arcs), its two borders, rays and progress."""

    def __init__(self, path: str | Path):
        spec = tomllib.loads(Path(path).read_text())
        self.half_width = spec["width"] / 2
        start = spec.get("start", {})
        x, y = start.get("x", 0.0), start.get("y", 0.0)
        heading = math.radians(start.get("heading_deg", 0.0))
        self.start = (x, y, heading)
        self.pieces = []  # dicts: kind, s0, length, start point and heading; arcs: centre, radius, turn, sweep
        s = 0.0
        for p in spec["pieces"]:
            if p["type"] == "straight":
                piece = {"kind": "line", "s0": s, "length": p["length"], "x": x, "y": y, "heading": heading}
                x, y = x + p["length"] * math.cos(heading), y + p["length"] * math.sin(heading)
            else:  # an arc turning left (+1) or right (-1)
                turn = 1.0 if p["direction"] == "left" else -1.0
                r, sweep = p["radius"], math.radians(p["angle_deg"])
                cx, cy = x - turn * r * math.sin(heading), y + turn * r * math.cos(heading)
                phi0 = math.atan2(y - cy, x - cx)  # the start point's angle seen from the centre
                piece = {"kind": "arc", "s0": s, "length": r * sweep, "x": x, "y": y, "heading": heading,
                         "cx": cx, "cy": cy, "r": r, "turn": turn, "sweep": sweep, "phi0": phi0}
                heading += turn * sweep
                x, y = cx + r * math.cos(phi0 + turn * sweep), cy + r * math.sin(phi0 + turn * sweep)
            piece["end_x"], piece["end_y"] = x, y
            self.pieces.append(piece)
            s += piece["length"]
        self.length = s
        # the borders: each straight gives two segments, each arc two concentric arcs (left = 1, right = 0)
        segs, arcs = [], []
        for p in self.pieces:
            for side, offset in ((1.0, self.half_width), (0.0, -self.half_width)):
                if p["kind"] == "line":
                    nx, ny = -math.sin(p["heading"]), math.cos(p["heading"])  # the left normal
                    dx, dy = p["length"] * math.cos(p["heading"]), p["length"] * math.sin(p["heading"])
                    segs.append((p["x"] + offset * nx, p["y"] + offset * ny, dx, dy, side))
                else:
                    arcs.append((p["cx"], p["cy"], p["r"] - p["turn"] * offset, p["phi0"], p["turn"], p["sweep"], side))
        self.segs = np.array(segs).reshape(-1, 5).T  # rows: ax, ay, dx, dy, side
        self.arcs = np.array(arcs).reshape(-1, 7).T  # rows: cx, cy, r, phi0, turn, sweep, side
        p = self.pieces
        self.p_kind_arc = np.array([q["kind"] == "arc" for q in p])
        self.p_s0 = np.array([q["s0"] for q in p])
        self.p_len = np.array([q["length"] for q in p])
        self.p_x, self.p_y = np.array([q["x"] for q in p]), np.array([q["y"] for q in p])
        self.p_heading = np.array([q["heading"] for q in p])
        self.p_end_x, self.p_end_y = np.array([q["end_x"] for q in p]), np.array([q["end_y"] for q in p])
        self.p_cx = np.array([q.get("cx", 0.0) for q in p])
        self.p_cy = np.array([q.get("cy", 0.0) for q in p])
        self.p_r = np.array([q.get("r", 1.0) for q in p])
        self.p_turn = np.array([q.get("turn", 0.0) for q in p])
        self.p_sweep = np.array([q.get("sweep", 0.0) for q in p])
        self.p_phi0 = np.array([q.get("phi0", 0.0) for q in p])

    def cast(self, x: float, y: float, angles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distances (R,) from (x, y) along ``angles`` (R,) to the first border, capped at MAX_RANGE,
        and which border each ray hits first (1 left, 0 right, 0.5 nothing within range)."""
        ux, uy = np.cos(angles)[:, None], np.sin(angles)[:, None]  # (R, 1) against (borders,)
        # segments a + s d, s in [0, 1]: solve x + t u = a + s d
        ax, ay, dx, dy, seg_side = self.segs
        wx, wy = ax - x, ay - y
        den = ux * dy - uy * dx
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (wx * dy - wy * dx) / den
            s = (wx * uy - wy * ux) / den
        t_seg = np.where((den != 0) & (t >= 0) & (s >= 0) & (s <= 1), t, np.inf)
        # arcs: |x + t u - c| = r, and the hit's angle seen from the centre within the arc's sweep
        cx, cy, r, phi0, turn, sweep, arc_side = self.arcs
        fx, fy = x - cx, y - cy
        b = ux * fx + uy * fy
        disc = b * b - (fx * fx + fy * fy - r * r)
        root = np.sqrt(np.maximum(disc, 0.0))
        t_arc = np.full(disc.shape, np.inf)
        for t in (-b - root, -b + root):
            hx, hy = x + t * ux - cx, y + t * uy - cy
            swept = (turn * (np.arctan2(hy, hx) - phi0)) % (2 * math.pi)
            on_arc = (swept <= sweep + 1e-12) | (swept >= 2 * math.pi - 1e-12)
            t_arc = np.where((disc >= 0) & (t >= 0) & on_arc, np.minimum(t_arc, t), t_arc)
        t_all = np.concatenate([t_seg, t_arc], axis=1)
        sides = np.concatenate([seg_side, arc_side])
        first = np.argmin(t_all, axis=1)
        dist = t_all[np.arange(len(angles)), first]
        side = np.where(dist <= MAX_RANGE, sides[first], 0.5)
        return np.minimum(dist, MAX_RANGE), side

    def locate(self, x: float, y: float) -> tuple[float, float]:
        """(progress along the centerline, distance from it) of a position: its projection on the nearest piece."""
        # straights: along and across the piece from its start point
        dx, dy = x - self.p_x, y - self.p_y
        along_line = dx * np.cos(self.p_heading) + dy * np.sin(self.p_heading)
        across_line = np.abs(-dx * np.sin(self.p_heading) + dy * np.cos(self.p_heading))
        # arcs: the angle swept from the start, taken within half a turn of the arc's middle
        fx, fy = x - self.p_cx, y - self.p_cy
        half = self.p_sweep / 2
        swept = (self.p_turn * (np.arctan2(fy, fx) - self.p_phi0) - half + math.pi) % (2 * math.pi) - math.pi + half
        along_arc = self.p_r * swept
        across_arc = np.abs(np.hypot(fx, fy) - self.p_r)
        along = np.where(self.p_kind_arc, along_arc, along_line)
        across = np.where(self.p_kind_arc, across_arc, across_line)
        # beyond a piece's ends, the distance is to the nearer end point
        inside = (along >= 0) & (along <= self.p_len)
        to_ends = np.minimum(np.hypot(dx, dy), np.hypot(x - self.p_end_x, y - self.p_end_y))
        dist = np.where(inside, across, to_ends)
        k = int(np.argmin(dist))
        last = k == len(self.pieces) - 1  # progress past the last piece's end counts (the finish line)
        a = max(along[k], 0.0) if last else min(max(along[k], 0.0), self.p_len[k])
        return self.p_s0[k] + a, dist[k]


# ---------------------------------------------------------------- the robot
def observe(track: PlainTrack, state: np.ndarray, noise: np.ndarray) -> np.ndarray:
    """The 5-d observation of one robot: state (x, y, heading, v), noise (3,) standard normals."""
    dist, side = track.cast(state[0], state[1], state[2] + RAY_ANGLES)
    ranges = np.clip(dist * (1 + SENSOR_NOISE * noise), 0, MAX_RANGE)
    ratio = min(max(ranges[0] / max(ranges[2], 1e-9), 0.0), RATIO_MAX)
    return np.array([ranges[0], ranges[1], ranges[2], ratio, side[1]])


def move(state: np.ndarray, action: np.ndarray, noise: np.ndarray) -> tuple[np.ndarray, float]:
    """One unicycle step: the next state and the executed speed; noise (2,) standard normals."""
    x, y, heading, v = state
    v_target = min(max(action[0], 0.0), V_MAX)
    omega = min(max(action[1], -OMEGA_MAX), OMEGA_MAX)
    v = v + min(max(v_target - v, -ACCEL * DT), ACCEL * DT)
    v_exec = max(v * (1 + SPEED_NOISE * noise[0]), 0.0)
    turn = omega * DT * (1 + TURN_NOISE * noise[1])
    mid = heading + turn / 2
    return np.array([x + v_exec * DT * math.cos(mid), y + v_exec * DT * math.sin(mid), heading + turn, v]), v_exec


# ---------------------------------------------------------------- the learner
class PlainPolicy:
    """DWL's policy: Eq. 1 per source, a source sampled by w_i support_i(z) (Eq. 6)."""

    def __init__(self, sources: dict[str, tuple[np.ndarray, np.ndarray]], bandwidth: float,
                 log_weights: dict[str, float] | None = None):
        self.names = list(sources)
        # each source's scaled points as (5, N): one row per observation dimension (module docstring)
        self.points = [((np.asarray(o, dtype=float) - OBS_LOW) / (OBS_HIGH - OBS_LOW)).T.copy()
                       for o, _ in sources.values()]
        self.actions = [np.asarray(a, dtype=float) for _, a in sources.values()]
        self.h = bandwidth
        self.log_w = np.array([(log_weights or {}).get(n, 0.0) for n in self.names])

    def predict(self, z: np.ndarray, points: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, float]:
        """Eq. 1 for one query (5,) and one source's points (5, N): the prediction (2,) and the
        log-support max_j log K_j."""
        log_k = -np.sum((points - z[:, None]) ** 2, axis=0) / (2 * self.h**2)
        top = log_k.max()
        k = np.exp(log_k - top)
        return k @ actions / k.sum(), top

    def act(self, obs: np.ndarray, u: float) -> tuple[np.ndarray, int, np.ndarray]:
        """The action for one observation, the source chosen and p(z), with a uniform u in [0, 1)."""
        z = (obs - OBS_LOW) / (OBS_HIGH - OBS_LOW)
        preds, log_support = [], []
        for points, actions in zip(self.points, self.actions):
            a, top = self.predict(z, points, actions)
            preds.append(a)
            log_support.append(top)
        s = self.log_w + np.array(log_support)
        p = np.exp(s - s.max())
        p /= p.sum()
        i = min(int(np.sum(np.cumsum(p) < u)), len(p) - 1)
        return preds[i], i, p


def generators(seed: int, run: int, namespace: int) -> tuple[np.random.Generator, np.random.Generator]:
    """(noise, source choice) generators of a run, from (seed, namespace, run) as DESIGN §1 says."""
    return tuple(np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed, spawn_key=(namespace, run, k))))
                 for k in (0, 1))


def run_episode(policy: PlainPolicy, track: PlainTrack, noise_rng: np.random.Generator,
                choice_rng: np.random.Generator, max_steps: int = round(TIME_LIMIT / DT)) -> dict:
    """One execution from the start pose until it ends: its steps, outcome, distance and mean speed
    (and, for the check, its observations, actions and choices)."""
    state = np.array([*track.start, 0.0])
    obs, act, chosen, speeds = [], [], [], []
    outcome, progress = "time_limit", 0.0
    for _ in range(max_steps):
        noise = noise_rng.standard_normal(5)  # speed, turn, three rays
        z = observe(track, state, noise[2:])
        a, i, _ = policy.act(z, choice_rng.random())
        state, v_exec = move(state, a, noise[:2])
        progress, off = track.locate(state[0], state[1])
        obs.append(z)
        act.append([min(max(a[0], 0.0), V_MAX), min(max(a[1], -OMEGA_MAX), OMEGA_MAX)])
        chosen.append(i)
        speeds.append(v_exec)
        if progress >= track.length:
            outcome = "success"
            break
        if off > track.half_width:
            outcome = "out_of_bounds"
            break
    distance = min(progress, track.length)
    mean_speed = float(np.mean(speeds)) if speeds else 0.0
    return {"steps": len(speeds), "outcome": outcome, "distance": distance, "mean_speed": mean_speed,
            "reward": 0.5 * distance / track.length + 0.5 * min(mean_speed / V_MAX, 1.0),
            "obs": np.array(obs), "act": np.array(act), "chosen": np.array(chosen)}


# ---------------------------------------------------------------- the check against dwl
def check() -> None:  # pragma: no cover - a script
    """How closely the baseline agrees with dwl: geometry on random points, the policy on random
    queries, and whole executions on the same random numbers."""
    import sidebyside  # noqa: F401  (one BLAS thread, as in the benchmarks)

    from dwl_cli.core.domain import RacetrackDomain
    from dwl_cli.core.models import PolicyConfig, RobotConfig
    from dwl_cli.core.policy import KernelPolicy, selection_probabilities
    from dwl_cli.core.rollout import execute
    from dwl_cli.core.track import Track
    from dwl_cli.files.loaders import load_track

    robot = RobotConfig()
    assert (robot.dt, robot.v_max, robot.omega_max, robot.accel, robot.max_range, robot.ratio_max) == (
        DT, V_MAX, OMEGA_MAX, ACCEL, MAX_RANGE, RATIO_MAX)
    assert np.allclose(np.radians(robot.sensor_angles_deg), RAY_ANGLES)
    rng = np.random.default_rng(1)
    root = Path(__file__).resolve().parents[1] / "tracks"
    print("baseline against dwl, max |difference|:")
    for name in ("paper", "paper-mirrored", "chicane"):
        mine, theirs = PlainTrack(root / f"{name}.toml"), Track(load_track(name))
        x0, x1 = theirs.px.min() - 1, theirs.px.max() + 2
        y0, y1 = theirs.py.min() - 1, theirs.py.max() + 2
        pts = np.column_stack([rng.uniform(x0, x1, 3000), rng.uniform(y0, y1, 3000)])
        ang = rng.uniform(-math.pi, math.pi, (3000, 3))
        dist, side = theirs.cast(pts[:, 0], pts[:, 1], ang, MAX_RANGE)
        loc = theirs.locate(pts[:, 0], pts[:, 1])
        d_cast = d_prog = d_off = 0.0
        side_diff = 0
        for j, (x, y) in enumerate(pts):
            d, s = mine.cast(x, y, ang[j])
            d_cast = max(d_cast, np.abs(d - dist[j]).max())
            side_diff += int((s != side[j]).sum())
            pr, off = mine.locate(x, y)
            d_prog, d_off = max(d_prog, abs(pr - loc.progress[j])), max(d_off, abs(off - loc.offset[j]))
        print(f"  {name}: length {abs(mine.length - theirs.length):.1e} m; 9,000 rays {d_cast:.1e} m, "
              f"{side_diff} sides differ; 3,000 positions: progress {d_prog:.1e} m, offset {d_off:.1e} m")
    # the policy: three sources of random points, random queries
    h = 0.15
    src = {n: (rng.uniform(0, 1, (2000, 5)) * OBS_HIGH, rng.uniform([0, -0.5], [1, 0.5], (2000, 2))) for n in "TAC"}
    lw = {"T": 0.3, "A": -0.2, "C": 0.0}
    mine = PlainPolicy(src, h, lw)
    theirs = KernelPolicy(PolicyConfig(bandwidth=h), src)
    q = rng.uniform(0, 1, (200, 5)) * OBS_HIGH
    pred = theirs.predict(q)
    p_dwl = selection_probabilities(np.array([lw[n] for n in "TAC"]), pred.log_support)
    d_act = d_sup = d_p = 0.0
    for j, z in enumerate(q):
        zs = (z - OBS_LOW) / (OBS_HIGH - OBS_LOW)
        for i in range(3):
            a, top = mine.predict(zs, mine.points[i], mine.actions[i])
            d_act, d_sup = max(d_act, np.abs(a - pred.act[j, i]).max()), max(d_sup, abs(top - pred.log_support[j, i]))
        d_p = max(d_p, np.abs(mine.act(z, 0.5)[2] - p_dwl[j]).max())
    print(f"  policy, 200 queries x 3 sources of 2,000 points, h = {h}: predictions {d_act:.1e}, "
          f"log-supports {d_sup:.1e}, p(z) {d_p:.1e}")
    # whole executions on the same random numbers (the same generators as dwl's evaluation runs)
    track_file, track = root / "paper.toml", Track(load_track("paper"))
    import sidebyside as sbs

    data = sbs.sources(2000, "expert", track)
    mine, theirs = PlainPolicy(data, h), KernelPolicy(PolicyConfig(bandwidth=h), data)
    plain_track = PlainTrack(track_file)
    same, first_diff, worst, worst_act = 0, [], 0.0, 0.0
    runs = 10
    for run in range(runs):
        ex = execute(theirs, np.zeros(3), RacetrackDomain(track, robot), 0, [run], namespace=1)[0]
        ep = run_episode(mine, plain_track, *generators(0, run, 1))
        k = min(ep["steps"], ex.episode.steps)
        dz = np.abs(ep["obs"][:k] - ex.episode.obs[:k]).max(axis=1)
        bad = np.flatnonzero((dz > 1e-6) | (ep["chosen"][:k] != ex.chosen[:k]))
        first_diff.append(int(bad[0]) if bad.size else None)
        same += ep["steps"] == ex.episode.steps and ep["outcome"] == ex.episode.outcome
        worst = max(worst, dz[: bad[0] if bad.size else k].max())
        da = np.abs(ep["act"][:k] - ex.episode.act[:k])[: bad[0] if bad.size else k].max()
        worst_act = max(worst_act, da)
    diverged = [d for d in first_diff if d is not None]
    print(f"  {runs} executions (h = {h}, 3 x 2,000 expert points, the same random numbers): {same} with the same "
          f"steps and outcome; {runs - len(diverged)} with the same source at every step, observations within "
          f"{worst:.1e} and actions within {worst_act:.1e}"
          + (f"; the others part at steps {diverged}" if diverged else ""))


if __name__ == "__main__":
    check()
