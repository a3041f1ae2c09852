"""The library calls behind the commands take one settings object, or its fields as keywords."""

from pathlib import Path

import pytest

from dwl_cli import store
from dwl_cli.app.check import check_store
from dwl_cli.app.evaluate import evaluate
from dwl_cli.app.info import info
from dwl_cli.app.plot import plot
from dwl_cli.app.settings import CheckSettings, EvaluateSettings, PlotSettings
from dwl_cli.errors import InputError


def test_a_settings_object_and_its_fields_as_keywords_are_the_same_call(practiced: Path):
    by_fields = evaluate(practiced, sources="T", runs=2, seed=3, record=False)
    assert evaluate(practiced, EvaluateSettings(sources="T", runs=2, seed=3, record=False)) == by_fields
    assert check_store(practiced, CheckSettings()) == check_store(practiced)
    with pytest.raises(TypeError, match="not both"):
        evaluate(practiced, EvaluateSettings(), runs=2)
    with pytest.raises(TypeError):
        evaluate(practiced, rule="paper")  # a field is named as its option: --update is update


def test_the_options_are_checked_by_the_call_naming_the_option(practiced: Path, tmp_path: Path):
    with pytest.raises(InputError, match="--deploy"):
        evaluate(practiced, deploy="best", record=False)
    with pytest.raises(InputError, match="--figure run needs --run"):
        plot(practiced, PlotSettings(figure="run", out=tmp_path / "run.png"))


def test_the_summarys_weights_are_the_ones_dwl_info_prints(practiced: Path):
    weights = store.read_summary(practiced).weights
    assert weights == {src["name"]: src["weight"] for src in info(practiced)["sources"]}
    assert sum(weights.values()) == pytest.approx(1.0)


def test_reproduce_refuses_one_eval_run_from_python_as_the_cli_does(tmp_path):
    from dwl_cli.app.reproduce import reproduce
    from dwl_cli.errors import InputError

    with pytest.raises(InputError, match="--evaluate-runs: expected at least 2, got 1"):
        reproduce(tmp_path / "out", evaluate_runs=1)
    assert not (tmp_path / "out").exists()
