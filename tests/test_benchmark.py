"""The benchmark with a known answer (issue 14): scenario construction, the ground truth, the scores, and
the recommended rule separating a good source from its corrupted copy."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import raised, refused
from hypothesis import given, settings
from hypothesis import strategies as st

from dwl_cli.experiments import benchmark as bench
from dwl_cli.core.models import PolicyConfig, RobotConfig
from dwl_cli.core.practice import Update
from dwl_cli.core.domain import RacetrackDomain
from dwl_cli.core.track import Track
from dwl_cli.core.values import BadValue
from dwl_cli.files.loaders import load_profile, load_track


@pytest.fixture(scope="module")
def paper():
    return Track(load_track("paper")), RobotConfig()


def test_corrupt_turns_flips_omega_on_whole_blocks():
    act = np.column_stack([np.full(100, 0.3), np.linspace(-1, 1, 100)])
    out, flipped = bench.corrupt_turns(act, np.random.default_rng(5), fraction=0.5, block=10)
    np.testing.assert_array_equal(out[:, 0], act[:, 0])
    np.testing.assert_array_equal(out[flipped, 1], -act[flipped, 1])
    np.testing.assert_array_equal(out[~flipped, 1], act[~flipped, 1])
    blocks = flipped.reshape(10, 10)
    assert (blocks == blocks[:, :1]).all() and 0 < blocks[:, 0].sum() < 10


@settings(max_examples=30, deadline=None)
@given(n=st.integers(1, 400), block=st.integers(1, 40), fraction=st.floats(0, 1), seed=st.integers(0, 2**32 - 1))
def test_corrupting_changes_only_the_turn_sign(n, block, fraction, seed):
    act = np.random.default_rng(seed).uniform(-1, 1, (n, 2))
    out, flipped = bench.corrupt_turns(act, np.random.default_rng(seed), fraction, block)
    assert flipped.shape == (n,)
    np.testing.assert_array_equal(np.abs(out), np.abs(act))
    np.testing.assert_array_equal(out[:, 0], act[:, 0])


def test_the_corrupted_scenario_is_a_copy_with_the_same_support(paper):
    pts = bench.corrupted_sources(load_profile("expert"), *paper, seed=0)
    (og, ag), (ox, ax) = pts["G"], pts["X"]
    np.testing.assert_array_equal(og, ox)
    share = np.mean(ag[:, 1] != ax[:, 1])
    assert 0.1 < share < 0.3  # about 20% of the blocks (where omega is not 0)
    again = bench.corrupted_sources(load_profile("expert"), *paper, seed=0)
    np.testing.assert_array_equal(again["X"][1], ax)  # from the seed alone


def test_the_teachers_scenario_gives_one_demonstration_each(paper):
    profiles = {n: load_profile(n) for n in bench.TEACHERS}
    pts = bench.teachers_sources(profiles, *paper, seed=0)
    assert list(pts) == list(bench.TEACHERS)
    assert all(len(o) > 100 and o.shape[1] == 5 for o, _ in pts.values())
    refused(raised(BadValue, bench.teachers_sources, {"expert": profiles["expert"]}, *paper, 0),
            "teachers:", "at least 2 teacher profiles")


def test_the_ground_truth_ranks_success_first_then_reward():
    single = {"a": {"success_rate": 0.9, "reward": 0.80}, "b": {"success_rate": 1.0, "reward": 0.70},
              "c": {"success_rate": 0.9, "reward": 0.75}}
    assert bench.ranking(single) == ["b", "a", "c"]


def test_rank_correlation_with_the_truth():
    assert bench.rank_correlation([0.5, 0.3, 0.2], [0, 1, 2]) == pytest.approx(1.0)
    assert bench.rank_correlation([0.2, 0.3, 0.5], [0, 1, 2]) == pytest.approx(-1.0)
    assert bench.rank_correlation([0.4, 0.5, 0.1], [0, 1, 2]) == pytest.approx(0.5)
    assert bench.rank_correlation([0.7, 0.3], [1, 0]) == -1.0 and bench.rank_correlation([0.5, 0.5], [0, 1]) == 0.0
    assert bench.rank_correlation([1 / 3] * 3, [0, 1, 2]) == 0.0


def test_score_rule_by_hand():
    single = {"G": {"success_rate": 1.0, "reward": 0.8}, "X": {"success_rate": 0.0, "reward": 0.4}}
    s = bench.score_rule(["G", "X"], [0.9, 0.1], single, {"success_rate": 1.0, "reward": 0.76},
                         {"success_rate": 0.5, "reward": 0.6})
    assert s["rho"] == 1.0 and s["worst_lowest"] and s["best_highest"]
    assert s["d_reward"] == pytest.approx(0.16) and s["d_success"] == 0.5 and s["gap"] == pytest.approx(0.05)
    tie = bench.score_rule(["G", "X"], [0.5, 0.5], single, s["learned"], s["equal"])
    assert not tie["worst_lowest"] and not tie["best_highest"]  # equal weights rank nothing


def test_rule_statistics_count_and_pair_over_seeds():
    rows = [{"rho": 1.0, "worst_lowest": True, "best_highest": True, "d_reward": d, "d_success": 0.1, "gap": 0.01}
            for d in (0.1, 0.2, 0.3)]
    st = bench.rule_statistics(rows, 2)
    assert (st["worst_lowest"], st["best_highest"], st["n_seeds"], st["chance_lowest"]) == (3, 3, 3, 0.5)
    assert st["d_reward"]["mean"] == pytest.approx(0.2) and st["d_reward"]["ci_low"] == pytest.approx(0.2 - 4.302653 * 0.1 / 3 ** 0.5, rel=1e-5)
    assert st["rho"]["mean"] == 1.0


@pytest.mark.slow
def test_the_recommended_rule_separates_a_good_source_from_its_corrupted_copy(paper):
    """Issue 14, item 4: on a small fixed scenario (corrupted, paper track, seed 0 of the tuning seeds, h = 0.016,
    8 practice runs) softmax-mean ends with nearly all the weight on G, having tried X, while the paper's
    rule stays near equal weights (its credited factor is 1 in expectation for both: tests/test_weights.py)."""
    track, robot = paper
    pts = bench.corrupted_sources(load_profile("expert"), track, robot, 0)
    job = bench.ScenarioJob(PolicyConfig.for_robot(robot, 0.016), pts, 0)
    rec, pap = bench.practise_rules([job], [Update("softmax-mean"), Update("paper")], RacetrackDomain(track, robot), 8)[0]
    assert "X" in rec["drivers"] and rec["final_weights"][0] > 0.99
    assert abs(pap["final_weights"][0] - 0.5) < 0.2
    assert set(pap["drivers"]) == {None}  # per step, no source drives a whole run


@pytest.mark.slow
def test_the_benchmark_scores_every_rule_on_the_same_runs(paper):
    track, robot = paper
    pts = bench.corrupted_sources(load_profile("expert"), track, robot, 1)
    job = bench.ScenarioJob(PolicyConfig.for_robot(robot, 0.05), pts, 1)
    one = bench.benchmark([job], [Update("paper"), Update("softmax-mean")], RacetrackDomain(track, robot), practice_runs=3, eval_runs=2)[0]
    assert set(one["rules"]) == {"paper", "softmax-mean"} and one["ground_truth"]["ranking"][0] in ("G", "X")
    assert set(one["ground_truth"]["equal"]) == {"step", "run"}
    sm = one["rules"]["softmax-mean"]
    assert sm["select"] == "run" and sm["equal"] == one["ground_truth"]["equal"]["run"]
    assert one["rules"]["paper"]["equal"] == one["ground_truth"]["equal"]["step"] == sm["equal_step"]
    alone = bench.benchmark([job], [Update("softmax-mean")], RacetrackDomain(track, robot), practice_runs=3, eval_runs=2)[0]
    assert alone["rules"]["softmax-mean"] == sm  # a rule's numbers do not depend on the rules beside it


@pytest.mark.slow
def test_the_ground_truth_takes_fig5s_runs_where_they_are_its_own(paper):
    """Fig. 5's conditions (each source alone, all with equal weights) on the same store, seed and runs are the
    ground truth's own runs: score_weights given them (known_truth) measures the rest and gives the same scores, ==."""
    from dwl_cli.experiments.evaluation import EvaluationJob, evaluate, paper_conditions
    from dwl_cli.core.selection import SourceSelection

    track, robot = paper
    pts = bench.corrupted_sources(load_profile("novice"), track, robot, 2)
    config = PolicyConfig.for_robot(robot, 0.05)
    job = bench.ScenarioJob(config, pts, 2)
    updates = [Update("paper"), Update("softmax-mean")]
    lw = [[np.log([0.3, 0.7]), np.log([0.6, 0.4])]]
    w = [[[0.3, 0.7], [0.6, 0.4]]]

    def fig5(seed=2, runs=3, selection=SourceSelection()):
        job = EvaluationJob(config, pts, {"G": 0.1, "X": -0.2}, seed, paper_conditions(["G", "X"]), selection)
        conds = evaluate(job, RacetrackDomain(track, robot), run_indices=range(runs))
        return {"seed": seed, "runs": runs, "select": selection.label, "conditions": conds}

    whole = bench.score_weights([job], updates, bench.Learned(lw, w), bench.Scoring(RacetrackDomain(track, robot), 3))
    known = bench.known_truth(fig5(), ["G", "X"], 2, 3)
    assert set(known["single"]) == {"G", "X"} and set(known["equal"]) == {1}
    assert bench.score_weights([job], updates, bench.Learned(lw, w), bench.Scoring(RacetrackDomain(track, robot), 3), [known]) == whole
    by_run = bench.known_truth(fig5(selection=SourceSelection(0)), ["G", "X"], 2, 3)  # alone per step only
    assert by_run["single"] is None and set(by_run["equal"]) == {0}
    assert bench.score_weights([job], updates, bench.Learned(lw, w), bench.Scoring(RacetrackDomain(track, robot), 3), [by_run]) == whole
    assert bench.known_truth(fig5(seed=3), ["G", "X"], 2, 3) is None  # other runs: nothing is the same
    assert bench.known_truth(fig5(runs=2), ["G", "X"], 2, 3) is None


@pytest.mark.slow
@settings(max_examples=200, deadline=None)
@given(st.lists(st.sampled_from([0.0, 0.1, 0.25, 0.5, 1.0, 2.0]), min_size=3, max_size=8), st.randoms())
def test_rank_correlation_is_scipys_spearman_rho(weights, rnd):
    """Spearman's rho without scipy.stats: the same number, bit for bit, ties and all."""
    from scipy import stats as sp

    order = list(range(len(weights)))
    rnd.shuffle(order)
    w, q = np.asarray(weights), -np.asarray(order, dtype=float)
    got = bench.rank_correlation(weights, order)
    if np.ptp(w) == 0:
        assert got == 0.0
    else:
        assert got == float(sp.spearmanr(w, q).statistic)
    assert np.array_equal(bench.average_ranks(w), sp.rankdata(w))
