"""Print the teacher-profile table of the README: each shipped profile on each shipped track.

    python benchmarks/teacher_table.py [--seeds 10]

For every profile and track: success rate, mean distance (m) and mean speed
(m/s) over runs 1..N of seed 0 (one run per seed index, all batched).
"""

from __future__ import annotations

import argparse

import numpy as np

from dwl_cli.core.models import RobotConfig
from dwl_cli.core.teachers import demonstrate_scripted
from dwl_cli.core.track import Track
from dwl_cli.io.loaders import load_profile, load_track, shipped_names


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10, help="runs per profile and track")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    robot = RobotConfig()
    print("| profile | track | success | distance m | mean speed m/s |")
    print("|---|---|---|---|---|")
    for name in ("expert", "cautious", "sloppy", "novice"):
        prof = load_profile(name)
        for track_name in shipped_names("tracks"):
            track = Track(load_track(track_name))
            demos = demonstrate_scripted(prof, track, robot, args.seed, range(1, args.seeds + 1))
            ok = sum(d.episode.outcome == "success" for d in demos)
            dist = np.mean([d.episode.distance for d in demos])
            speed = np.mean([d.episode.mean_speed for d in demos])
            print(f"| {name} | {track_name} ({track.length:.2f} m) | {ok}/{len(demos)} | {dist:.2f} | {speed:.3f} |")


if __name__ == "__main__":
    main()
