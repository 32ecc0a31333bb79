"""The reports' paired differences on hand-made evaluations with known probabilities."""

import numpy as np
import pytest

import competency as cp
from competency.evaluate import Evaluation, rerun_scores, score_probabilities, statistics
from competency.metrics import Paired, paired_differences
from competency.report import (
    model_order,
    paired_cell,
    paired_label,
    table_cells,
    table_markdown,
)

R = 4


def hand_made(forecasts: dict[str, list[float]], k: list[int]) -> Evaluation:
    """An evaluation of B instances with ``k [B]`` successes in R re-runs (the scored run
    succeeds where k > R / 2) and the given forecast probabilities per model kind."""
    k = np.asarray(k)
    B = len(k)
    ev = Evaluation("hand", "none", np.arange(B), np.zeros((B, 1)), k > R / 2, k, R, 0, 0.0)
    ev.oracle = cp.oracle_brier(k, R)
    for kind, f in forecasts.items():
        ev = ev.with_score(score_probabilities(ev, np.asarray(f), kind, n_samples=10))
    return ev


def test_a_gap_on_every_instance_is_measurable_and_a_symmetric_one_is_not():
    # k = 0: each instance's Brier against the re-runs is f^2
    ev = hand_made(
        {"rvae": [0.1, 0.1, 0.3, 0.3], "mlp": [0.3, 0.3, 0.5, 0.5], "rnn": [0.3, 0.3, 0.1, 0.1]},
        [0, 0, 0, 0],
    )
    rows = {row[0]: row for row in table_cells(ev)}
    # 0.01 - 0.09 and 0.09 - 0.25 average -0.12; the bootstrap resamples the two gaps
    assert rows["RVAE - MLP"][-1] == "-0.1200 [-0.1600, -0.0800] lower"
    assert rows["RVAE - RNN"][-1] == "+0.0000 [-0.0800, +0.0800]"  # holds 0: no marker
    assert rows["Recurrent VAE"][-1].startswith("0.0500 [")  # mean of 0.01, 0.01, 0.09, 0.09
    assert rows["Oracle (floor)"][-1] == "0.0000"
    assert "| RVAE - MLP |  |  |  |  | **-0.1200 [-0.1600, -0.0800]** lower |" in (
        table_markdown(ev)
    )


def test_cells_match_paired_interval_on_the_rerun_brier():
    rng = np.random.default_rng(1)
    B = 30
    k = rng.integers(0, R + 1, B)
    forecasts = {kind: rng.uniform(0, 1, B).round(2) for kind in ("rvae", "mlp", "rnn")}
    ev = hand_made(forecasts, k)
    rerun = {kind: cp.rerun_brier(f, k, R) for kind, f in forecasts.items()}
    for kind in ("mlp", "rnn"):
        d = Paired("rvae", kind, *cp.paired_interval(rerun["rvae"], rerun[kind]))
        assert paired_differences(rerun_scores(ev), ev.scores, "rvae")[kind] == pytest.approx(d)
        assert statistics(ev).paired_rerun[kind] == pytest.approx(d)  # what the report shows
        row = next(r for r in table_cells(ev) if r[0] == paired_label(d.a, d.b))
        assert row[-1] == f"{d.mean:+.4f} [{d.low:+.4f}, {d.high:+.4f}]" + (
            f" {d.verdict}" if d.verdict else ""
        )


@pytest.mark.parametrize(
    "low,high,verdict", [(-0.2, -0.1, "lower"), (0.1, 0.2, "higher"), (-0.1, 0.1, "")]
)
def test_the_verdict_says_which_side_of_zero_the_whole_interval_lies(low, high, verdict):
    d = Paired("rvae", "mlp", (low + high) / 2, low, high)
    assert d.verdict == verdict
    assert paired_cell(d, bold=True).startswith("**" if verdict else f"{d.mean:+.3f}")


def test_an_unknown_kind_shows_by_name_and_a_missing_reference_gives_no_rows():
    ev = hand_made({"rvae": [0.1, 0.2], "rvae-x": [0.2, 0.2], "mlp": [0.3, 0.4]}, [0, 1])
    assert model_order(ev.scores) == ["rvae", "mlp", "rvae-x"]
    names = [row[0] for row in table_cells(ev)]
    assert names == ["Recurrent VAE", "rvae-x", "Probabilistic MLP", "Oracle (floor)"] + [
        "RVAE - rvae-x",
        "RVAE - MLP",
    ]
    del ev.scores["rvae"]
    assert [row[0] for row in table_cells(ev)][-1] == "Oracle (floor)"


def test_self_confidence_lines_score_the_real_runs_and_each_model_against_the_standard():
    from competency.experiment import OutcomeSamples
    from competency.report import self_confidence_lines

    task = cp.get_task("pusher-stochastic")  # standard: time_to_target <= 7.5 s
    real = {"time_to_target": np.array([3.5, 5.5, np.inf, 9.5])}  # margins 4, 2, -7.5, -2
    models = {"mlp": {"time_to_target": np.array([6.5, 8.5])}}  # margins 1, -1
    fill = {o.name: np.zeros(4) for o in task.outcomes if o.name != "time_to_target"}
    samples = OutcomeSamples(3, {**real, **fill}, {"mlp": {**models["mlp"], **fill}})
    # (UPM - LPM) / (UPM + LPM): real (6 - 9.5) / 15.5; the MLP (1 - 1) / 2
    assert self_confidence_lines(task, samples) == [
        "  self-confidence (FaMSeC, -1 to 1) that time_to_target <= 7.5 s: real runs -0.23, "
        "Probabilistic MLP +0.00"
    ]


def test_statistics_are_computed_once_and_the_table_only_formats_them():
    ev = hand_made({"rvae": [0.1, 0.1, 0.3, 0.3], "mlp": [0.3, 0.3, 0.5, 0.5]}, [0, 0, 0, 0])
    stats = statistics(ev)
    # k = 0: the Brier against the re-runs is f^2 per instance
    assert stats.rerun["mlp"] == pytest.approx([0.09, 0.09, 0.25, 0.25])
    assert stats.rerun_brier["mlp"].mean == pytest.approx(0.17)
    assert stats.scored["rvae"] == pytest.approx([0.01, 0.01, 0.09, 0.09])  # o = 0
    rb = stats.rerun_brier["rvae"]
    rows = {row[0]: row for row in table_cells(ev)}
    assert rows["Recurrent VAE"][-1] == f"{rb.mean:.4f} [{rb.low:.4f}-{rb.high:.4f}]"


def test_a_real_runs_statement_is_rendered_as_a_frequency_not_edited_afterwards():
    said = cp.statement(4, 6, "the ball reaches the target", runs="real runs", observed=True)
    assert said.text.startswith("67% of runs (95% interval 30-90%, 6 real runs) that the ball")
    model = cp.statement(4, 6, "the ball reaches the target")
    assert model.text.startswith("67% confidence (95% interval 30-90%, 6 forecasts)")
    noted = cp.outcomes.Statement(**{**model.__dict__, "notes": ("low trust", "calibrated 60%")})
    assert noted.text == model.text + "; low trust; calibrated 60%"


def test_the_calibration_figure_draws_one_small_panel_per_model(tmp_path):
    """One panel per model side by side (and its counts beneath), not every model overlaid
    in one: the figure grows by one panel's width per model."""
    from PIL import Image

    from competency.report import calibration_plot

    k = [0, 1, 2, 3, 4, 4]
    one = hand_made({"rvae": [0.1, 0.3, 0.5, 0.7, 0.9, 0.9]}, k)
    three = hand_made({m: [0.1, 0.3, 0.5, 0.7, 0.9, 0.9] for m in ("rvae", "mlp", "rnn")}, k)
    widths = []
    for ev, name in ((one, "one.png"), (three, "three.png")):
        with Image.open(calibration_plot(ev, tmp_path / name)) as im:
            widths.append(im.width)
            height = im.height
    assert widths[1] - widths[0] == pytest.approx(2 * 2.7 * 110, abs=2)  # two more panels
    assert height == pytest.approx(4.6 * 110, abs=2)  # the same height, whatever the models
