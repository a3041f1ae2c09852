"""Print the teacher-profile table: each shipped profile on each shipped track, on held-out seeds.

    python benchmarks/teacher_table.py [--first 100] [--count 10]

One demonstration per seed S in FIRST..FIRST+COUNT-1, the one `dwl demonstrate
--profile P --track T --seed S` records in a new store (run 1 of seed S).  For
every profile and track: demonstrations completed, mean distance (m), mean
speed (m/s), mean |lateral offset| from the centerline (m), and two figures of
coarseness: key presses per second (both axes) and the mean size of a change of
the turn-rate set-point (rad/s).  The defaults are chosen on seeds 0-9 of the
paper track; the table is meant for seeds 100 and up.
"""

from __future__ import annotations

import argparse

import numpy as np

from dwl_cli.core.models import RobotConfig
from dwl_cli.core.teachers import Demonstration, demonstrate_scripted
from dwl_cli.core.track import Track
from dwl_cli.files.loaders import load_profile, load_track, shipped_names

PROFILES = ("expert", "novice", "cautious", "sloppy")
RUN = 1  # the run index of a new store's first demonstration (store.Transaction.next_run_id)


def figures(demos: list[Demonstration], track: Track, robot: RobotConfig) -> dict[str, float]:
    """Completed count and the means over ``demos`` of distance, speed, |lateral|, presses/s and |d omega|."""
    lat, rate, dw = [], [], []
    for d in demos:
        ep = d.episode
        lat.append(np.mean(np.abs(track.locate(ep.pose[:, 0], ep.pose[:, 1]).lateral)))
        rate.append(sum(len(k.split("+")) for k in d.keys if k) / (ep.steps * robot.dt))
        change = np.abs(np.diff(np.concatenate([[0.0], ep.act[:, 1]])))
        dw.append(change[change > 1e-12].mean() if (change > 1e-12).any() else 0.0)
    return {
        "completed": sum(d.episode.outcome == "success" for d in demos),
        "distance": float(np.mean([d.episode.distance for d in demos])),
        "speed": float(np.mean([d.episode.mean_speed for d in demos])),
        "lateral": float(np.mean(lat)),
        "presses": float(np.mean(rate)),
        "turn_change": float(np.mean(dw)),
    }


def table(seeds: list[int], robot: RobotConfig | None = None) -> list[str]:
    """The table's markdown lines for the demonstrations of ``seeds``."""
    robot = robot or RobotConfig()
    lines = [
        "| profile | track | completed | distance m | mean speed m/s | mean abs lateral m | presses/s | mean abs d omega rad/s |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name in PROFILES:
        prof = load_profile(name)
        for track_name in shipped_names("tracks"):
            track = Track(load_track(track_name))
            demos = [demonstrate_scripted(prof, track, robot, s, [RUN])[0] for s in seeds]
            f = figures(demos, track, robot)
            lines.append(
                f"| {name} | {track_name} ({track.length:.2f} m) | {f['completed']}/{len(demos)} | {f['distance']:.2f} "
                f"| {f['speed']:.3f} | {f['lateral']:.3f} | {f['presses']:.1f} | {f['turn_change']:.3f} |"
            )
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--first", type=int, default=100, help="first seed (held out: the defaults were tuned on 0-9)")
    ap.add_argument("--count", type=int, default=10, help="number of seeds, one demonstration each")
    args = ap.parse_args()
    seeds = list(range(args.first, args.first + args.count))
    print(f"Seeds {seeds[0]}-{seeds[-1]}: run {RUN} of each, as `dwl demonstrate --seed S` records it in a new store.")
    print()
    print("\n".join(table(seeds)))


if __name__ == "__main__":
    main()
