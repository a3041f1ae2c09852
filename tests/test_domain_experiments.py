"""The learner's experiments take a domain: on Pendulum-v1 (a GymDomain) practice runs adapt the weights and
evaluation, relearning, the benchmark and the weighing values run and give the same numbers in batches and in
worker processes, and what needs the racetrack (the local rule's step credits, the scripted advisor) is refused."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("gymnasium")

from dwl_cli.app import parallel  # noqa: E402
from dwl_cli.core.advisors import ScriptedAdvisor  # noqa: E402
from dwl_cli.core.models import PolicyConfig  # noqa: E402
from dwl_cli.core.practice import Learner, Teaching, Update, practice_run  # noqa: E402
from dwl_cli.core.rules import RunOutcome  # noqa: E402
from dwl_cli.envs.experts import graded, graded_runs, pendulum  # noqa: E402
from dwl_cli.envs.gym_domain import GymDomain  # noqa: E402
from dwl_cli.errors import InputError  # noqa: E402
from dwl_cli.experiments import benchmark as bench  # noqa: E402
from dwl_cli.experiments.evaluation import (  # noqa: E402
    EvaluationJob, RelearnJob, evaluate, evaluate_chunk, merge_evaluations, merge_relearn, paper_conditions, relearn,
    relearn_chunk, relearn_tasks, warm_up)
from dwl_cli.experiments.weighing.values import ValueJob, measure_values  # noqa: E402
from dwl_cli.files.loaders import load_profile  # noqa: E402

NAMES = ("expert", "noisy")
CONFIG = PolicyConfig(obs_low=(-1.0, -1.0, -8.0), obs_high=(1.0, 1.0, 8.0), bandwidth=0.05)  # the env's bounds


@pytest.fixture(scope="module")
def pendulum_domain():
    """Pendulum-v1 and the points of two sources: 3 runs of the expert and 3 of a noisy, corrupted copy."""
    dom = GymDomain("Pendulum-v1", threshold=-400.0, reward_bounds=(-1500.0, 0.0))
    good, _ = graded_runs(dom, graded(dom, pendulum), 0, range(3))
    bad, _ = graded_runs(dom, graded(dom, pendulum, noise=2.0, corrupt=0.5), 0, range(100, 103))
    points = {name: (np.concatenate([e.obs for e in eps]), np.concatenate([e.act for e in eps]))
              for name, eps in zip(NAMES, (good, bad))}
    return dom, points


def test_practice_runs_with_softmax_mean_adapt_the_weights(pendulum_domain):
    dom, points = pendulum_domain
    update = Update("softmax-mean")
    learner = Learner(CONFIG, points, {n: 0.0 for n in NAMES})
    drivers = []
    for i in range(6):
        res = practice_run(learner, dom, seed=0, run_index=i, update=update)
        trace = res.trace
        ep = trace.episode
        assert trace.track == "Pendulum-v1" and ep.obs.shape == (200, 3) and ep.act.shape == (200, 1)
        assert res.new_data == {} and res.feedback.stretches == ()
        drivers.append(trace.extra["driver"])
        outcome = RunOutcome(float(ep.reward), ep.outcome == "success", trace.extra["driver"])
        learner = Learner(CONFIG, points, res.log_weights, (*learner.history, outcome))
    assert set(drivers) == set(NAMES)  # both sources drove a run
    w = learner.log_weights
    assert w["expert"] != w["noisy"] and w != {n: 0.0 for n in NAMES}, w  # each source's runs moved its weight


def test_evaluation_on_the_env_is_the_same_in_batches(pendulum_domain):
    dom, points = pendulum_domain
    job = EvaluationJob(CONFIG, points, {n: 0.0 for n in NAMES}, 0, paper_conditions(list(NAMES)))
    whole = evaluate(job, dom, run_indices=range(4))
    assert merge_evaluations([evaluate(job, dom, run_indices=[2, 0]), evaluate(job, dom, run_indices=[1, 3])]) == whole
    assert [c["name"] for c in whole] == ["expert", "noisy", "all-equal", "all-learned"]
    assert all(c["n"] == 4 and 0.0 <= r["reward"] <= 1.0 and r["steps"] <= 200 for c in whole for r in c["per_run"])


def test_relearning_on_the_env_is_the_same_in_batches(pendulum_domain):
    dom, points = pendulum_domain
    update = Update("softmax-mean")
    rec = relearn(RelearnJob(CONFIG, points, 0, range(3)), dom, runs=4, update=update)
    assert rec["sources"] == list(NAMES) and rec["n_repeats"] == 3
    parts = [relearn_chunk(RelearnJob(CONFIG, points, 0, range(3)), dom, 4, update, reps) for reps in ([1], [0, 2])]
    assert merge_relearn(parts) == rec
    assert not np.allclose(rec["final_weights"], 0.5)  # the weights moved from equal
    with_paper = relearn_tasks([(RelearnJob(CONFIG, points, 0, range(3)), u) for u in (update, Update("paper"))], dom,
                               runs=4)
    assert with_paper[0] == rec


@pytest.mark.slow
def test_evaluation_and_relearning_in_two_worker_processes_give_the_serial_numbers(pendulum_domain):
    dom, points = pendulum_domain
    job = EvaluationJob(CONFIG, points, {n: 0.0 for n in NAMES}, 0, paper_conditions(list(NAMES)))
    parts = parallel.run_chunks(evaluate_chunk, range(4), workers=2, args=(job, dom))
    assert len(parts) == 2 and merge_evaluations(parts) == evaluate(job, dom, run_indices=range(4))
    update = Update("softmax-mean")
    rjob = RelearnJob(CONFIG, points, 0, range(2))
    parts = parallel.run_chunks(relearn_chunk, range(2), workers=2, args=(rjob, dom, 3, update))
    assert merge_relearn(parts) == relearn(rjob, dom, runs=3, update=update)


def test_the_benchmark_and_the_weighing_values_run_on_the_env(pendulum_domain):
    dom, points = pendulum_domain
    job = bench.ScenarioJob(CONFIG, points, 0)
    out = bench.benchmark([job], [Update("softmax-mean")], dom, practice_runs=3, eval_runs=2)[0]
    assert sorted(out["ground_truth"]["ranking"]) == sorted(NAMES)
    assert len(out["rules"]["softmax-mean"]["practice_rewards"]) == 3
    subsets = [frozenset({"expert"}), frozenset(NAMES)]
    values = measure_values([ValueJob(CONFIG, points, 0, subsets)], dom, 2)[0]
    assert set(values) == set(subsets) and all(v["runs"] == 2 and 0.0 <= v["reward"] <= 1.0 for v in values.values())
    warm_up(dom)  # a worker's warm-up on the env


def test_what_needs_the_racetrack_is_refused_on_the_env_in_one_line(pendulum_domain):
    dom, points = pendulum_domain
    local = Update("local")
    learner = Learner(CONFIG, points, {n: 0.0 for n in NAMES})
    calls = [lambda: practice_run(learner, dom, seed=0, run_index=0, update=local),
             lambda: relearn(RelearnJob(CONFIG, points, 0, [0]), dom, runs=1, update=local),
             lambda: bench.practise_rules([bench.ScenarioJob(CONFIG, points, 0)], [local], dom, 1)]
    for call in calls:
        with pytest.raises(InputError) as err:
            call()
        msg = str(err.value)
        assert "\n" not in msg and "local rule" in msg and "Pendulum-v1 has no step credits" in msg, msg
    advised = Teaching(ScriptedAdvisor(load_profile("expert")))
    with pytest.raises(InputError, match="the scripted advisor needs the racetrack") as err:
        practice_run(learner, dom, seed=0, run_index=0, teaching=advised)
    assert "\n" not in str(err.value)
