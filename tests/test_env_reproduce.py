"""`dwl reproduce --env ID`: the scenarios with a known answer in a Gymnasium env, their sources made from an
expert (dwl_cli/envs/benchmarks.py): the sources' hand-checked construction, the command end to end on the
README's own env and on Pendulum-v1, the same numbers whatever the seeds run with, and the refusals."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from helpers import dwl, refused

pytest.importorskip("gymnasium")

from dwl_cli.envs.benchmarks import (  # noqa: E402
    BENCHMARKS,
    CORRUPT_BLOCK,
    SHRINK,
    EnvBenchmark,
    mirrored,
    scenario_points,
)

README = Path(__file__).resolve().parents[1] / "README.md"
MYMOD = re.search(r"```python\n(.*?)```", README.read_text().split("## Your own environment", 1)[1], re.S).group(1)
"""The README's own env (mymod:MyEnv-v0, with is_success and a step limit) and its expert."""
USER = ("--env", "mymod:MyEnv-v0", "--expert", "policy:mymod:expert", "--return-bounds=-30,0")
SMALL = ("--rules", "softmax-mean", "--practice-runs", 3, "--scenario-evaluate-runs", 2, "--quiet")


@pytest.fixture
def in_user_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    (tmp_path / "mymod.py").write_text(MYMOD)
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    return tmp_path


def test_mirrored_reflects_through_the_centre_of_the_box_and_through_zero_where_it_is_unbounded() -> None:
    act = np.array([[0.5, -1.0, 3.0], [0.25, 1.5, -2.0]])
    low, high = np.array([-1.0, 0.0, -np.inf]), np.array([1.0, 2.0, np.inf])
    got = mirrored(act, np.array([True, False]), low, high)
    assert got.tolist() == [[-0.5, 3.0, -3.0], [0.25, 1.5, -2.0]]
    assert act.tolist() == [[0.5, -1.0, 3.0], [0.25, 1.5, -2.0]]  # a copy


def _bench(**changes) -> EnvBenchmark:
    return EnvBenchmark(**{**dict(env_id="Pendulum-v1", expert=BENCHMARKS["Pendulum-v1"].expert,
                                  reward_bounds=(-1500.0, 0.0), threshold=-400.0, region_dim=1, episodes=2), **changes})


def test_the_sources_of_each_scenario_are_the_experts_episodes_changed_where_the_scenario_says() -> None:
    bench = _bench()
    domain = bench.domain()
    g_obs, g_act = scenario_points("corrupted", bench, domain, 3)["G"]
    assert g_obs.shape == (400, 3) and g_act.shape == (400, 1)  # two 200-step episodes
    x_obs, x_act = scenario_points("corrupted", bench, domain, 3)["X"]
    flipped = x_act[:, 0] != g_act[:, 0]
    assert np.array_equal(x_obs, g_obs) and np.array_equal(x_act[flipped], -g_act[flipped])
    starts = np.flatnonzero(np.diff(np.r_[0, flipped.astype(int)]) == 1)
    assert len(starts) and all(s % CORRUPT_BLOCK == 0 for s in starts)  # whole 15-step blocks
    reg = scenario_points("regional", bench, domain, 3)
    region = g_obs[:, 1] > np.median(g_obs[:, 1])
    assert np.array_equal(reg["X"][1][region], -g_act[region]) and np.array_equal(reg["X"][1][~region], g_act[~region])
    assert np.allclose(reg["S"][1], SHRINK * g_act)  # Pendulum's torque Box is centred on 0
    comp = scenario_points("complement", bench, domain, 3)
    assert np.array_equal(comp["A"][1], reg["X"][1]) and np.array_equal(comp["B"][1][region], g_act[region])
    teachers = scenario_points("teachers", bench, domain, 3)
    assert list(teachers) == ["expert", "noisy", "laggy"] and np.array_equal(teachers["expert"][1], g_act)
    assert not np.array_equal(teachers["noisy"][1], g_act)


@pytest.mark.slow
def test_reproduce_on_a_users_own_env_writes_every_scenario_and_gives_each_seed_its_numbers_alone_or_in_shards(
        in_user_dir: Path) -> None:
    r = dwl("reproduce", *USER, "--seeds", 2, "--out", "both", *SMALL)
    assert r.exit_code == 0, r.stderr
    assert "Scenario" in r.stdout and "softmax-mean" in r.stdout
    summary = json.loads((in_user_dir / "both" / "summary.json").read_text())
    st = summary["settings"]
    assert (st["env"], st["expert"], st["return_bounds"], st["scenario"]) == ("mymod:MyEnv-v0", "mymod:expert",
                                                                              [-30.0, 0.0], "all")
    assert "track" not in st and st["teachers"] == ["expert", "noisy", "laggy"]
    assert list(summary["scenarios"]) == ["teachers", "corrupted", "regional", "complement"]
    report = (in_user_dir / "both" / "report.md").read_text()
    assert "env `mymod:MyEnv-v0`, expert `mymod:expert`" in report and "mirrored" in report
    alone = dwl("reproduce", *USER, "--seed", 1, "--out", "one", *SMALL)
    assert alone.exit_code == 0, alone.stderr
    one = json.loads((in_user_dir / "one" / "summary.json").read_text())

    def numbers(result: dict) -> dict:
        return {sc: {k: v for k, v in x.items() if k != "rules"} | {"weights": x["rules"]["softmax-mean"]["weights"],
                                                                    "learned": x["rules"]["softmax-mean"]["learned"]}
                for sc, x in result["scenarios"].items()}

    assert numbers(summary["results"][1]) == numbers(one["results"][0])
    for i in (0, 1):  # the same seeds in two shards, merged
        shard = dwl("reproduce", *USER, "--seeds", 2, "--out", "sh", "--shard", f"{i}/2", *SMALL)
        assert shard.exit_code == 0, shard.stderr
    merged = dwl("merge", "sh/shard-0-of-2.json", "sh/shard-1-of-2.json", "--out", "sh", "--quiet")
    assert merged.exit_code == 0, merged.stderr
    both = json.loads((in_user_dir / "sh" / "summary.json").read_text())
    assert [numbers(r) for r in both["results"]] == [numbers(r) for r in summary["results"]]


@pytest.mark.slow
def test_reproduce_on_pendulum_scores_the_rule_and_the_methods_against_the_ground_truth(tmp_path: Path) -> None:
    r = dwl("reproduce", "--env", "Pendulum-v1", "--scenario", "corrupted", "--methods", "uniform,best-single",
            "--out", tmp_path / "p", *SMALL)
    assert r.exit_code == 0, r.stderr
    summary = json.loads((tmp_path / "p" / "summary.json").read_text())
    assert summary["settings"]["success_return"] == -400.0 and summary["settings"]["expert"].endswith(":pendulum")
    res = summary["results"][0]["scenarios"]["corrupted"]
    assert res["sources"] == ["G", "X"] and res["points"] == {"G": 10000, "X": 10000}
    assert set(res["methods"]) == {"uniform", "best-single"} and set(res["rules"]) == {"softmax-mean"}
    assert sorted(res["ground_truth"]["ranking"]) == ["G", "X"]


@pytest.mark.parametrize("args, fragments", [
    (("--env", "Pendulum-v1", "--scenario", "paper"), ("--scenario", "racetrack", "teachers")),
    (("--env", "Pendulum-v1", "--scenario", "corrupted", "--rules", "local"), ("--rules", "local", "step credits")),
    (("--env", "mymod:MyEnv-v0"), ("--env mymod:MyEnv-v0", "--expert policy:MODULE:ATTR", "--return-bounds")),
    (("--env", "mymod:MyEnv-v0", "--expert", "mymod:expert", "--return-bounds=-30,0"), ("--expert", "policy:")),
    (("--env", "mymod:MyEnv-v0", "--expert", "policy:mymod:nothing", "--return-bounds=-30,0"), ("nothing",)),
    (("--env", "mymod:MyEnv", "--expert", "policy:mymod:expert", "--return-bounds=-30,0"),
     ("no step limit", "max_episode_steps")),
    (("--env", "NoSuchEnv-v9",), ("NoSuchEnv-v9",)),
    (("--expert", "policy:mymod:expert"), ("--expert", "without --env")),
    (("--env", "Pendulum-v1", "--return-bounds", "0,-1"), ("--return-bounds", "LO < HI")),
])
def test_bad_env_options_are_refused_in_one_line_before_anything_is_written(in_user_dir: Path, args, fragments) -> None:
    refused(dwl("reproduce", *args, "--out", "out", "--quiet"), *fragments)
    assert not (in_user_dir / "out").exists()
