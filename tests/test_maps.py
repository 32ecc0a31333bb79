"""`competency map`: the forecast P(success) over two state dimensions, with real checks
and rules; a perfect model of a deterministic world makes every check agree exactly."""

import sys

import numpy as np
import pytest

import competency as cp
from competency import cli
from competency.errors import InputError
from competency.maps import competency_map

WIDE = (-0.6, 0.6)  # pole angles from sure recoveries to sure falls


def test_a_perfect_model_maps_what_the_real_runs_do(true_model):
    task = cp.get_task("cartpole-deterministic")
    agent = task.make_agent("lqr")
    cmap = competency_map(true_model, task, agent, 2, 3, grid=7, x_range=WIDE, y_range=WIDE,
                          state=np.zeros(4), n_samples=1, checks=3, n_real=2, depth=2)  # fmt: skip
    assert cmap.probability.shape == (7, 7) and set(np.unique(cmap.probability)) <= {0.0, 1.0}
    assert cmap.probability[3, 3] == 1.0  # upright and still: the LQR holds it
    assert cmap.probability[0, 0] == 0.0 and cmap.probability[-1, -1] == 0.0
    assert not cmap.flagged.any()  # nothing to check against: no support kept
    assert len(cmap.checks) == 3
    for c in cmap.checks:  # the world is deterministic and the model is the world
        assert c.successes == c.runs * c.forecast
    assert sum(r.share for r in cmap.rules) == pytest.approx(1.0)
    best = max(cmap.rules, key=lambda r: r.forecast)
    assert best.forecast > 0.5 and any("pole angle (rad)" in c for c in best.conditions)
    assert min(r.forecast for r in cmap.rules) < 0.2


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"x_dim": 4}, "not a state dimension"),
        ({"y_dim": 2}, "same dimension"),
        ({"grid": 1}, "at least 2 cells"),
        ({"x_range": (0.3, 0.1)}, "is empty"),
    ],
)
def test_bad_map_input_is_one_line(true_model, kwargs, message):
    task = cp.get_task("cartpole-deterministic")
    args = {"x_dim": 2, "y_dim": 3, "grid": 3, "n_samples": 1, **kwargs}
    with pytest.raises(InputError, match=message):
        competency_map(true_model, task, task.make_agent("lqr"), **args)


def test_map_on_the_command_line(trained, tmp_path, capsys, monkeypatch):
    path = trained["mlp"].save(tmp_path / "mlp.pt")
    png = tmp_path / "map.png"
    argv = ["competency", "map", str(path), "--x", "pole angle", "--y", "3", "--agent", "lqr",
            "--preset", "tiny", "--grid", "4", "--samples", "2", "--checks", "1", "--real", "2",
            "--out", str(png)]  # fmt: skip
    monkeypatch.setattr(sys, "argv", argv)
    with pytest.raises(SystemExit) as e:
        cli.main()
    out = capsys.readouterr().out
    assert e.value.code in (0, None)
    assert "4 x 4 cells, N = 2" in out and "real check at" in out and "forecast" in out
    assert png.stat().st_size > 10_000
    monkeypatch.setattr(sys, "argv", [*argv[:4], "pole", *argv[5:]])
    with pytest.raises(SystemExit) as e:
        cli.main()
    err = capsys.readouterr().err.strip().splitlines()
    assert e.value.code == 1 and len(err) == 1 and "names 2 state dimensions" in err[0]


def test_a_refined_map_spends_its_forecasts_where_they_tell(trained):
    task = cp.get_task("cartpole-stochastic")
    agent, model = task.make_agent("lqr"), trained["mlp"]
    args = {"grid": 8, "x_range": WIDE, "y_range": WIDE, "seed": 0}
    flat = competency_map(model, task, agent, 2, 3, n_samples=8, refine=False, **args)
    assert (flat.samples == 8).all()
    fine = competency_map(model, task, agent, 2, 3, n_samples=8, **args)
    n, p = fine.samples, fine.probability
    assert set(np.unique(n)) <= {2, 8, 16} and (n == 2).any()
    settled = n == 2  # unanimous in 2 forecasts, as all eight neighbours are
    assert set(np.unique(p[settled])) <= {0.0, 1.0}
    share = p[n == 8]  # refined once: outside the uncertain band
    assert ((share < 0.2) | (share > 0.8)).all() and n.sum() < flat.samples.sum()
    agree = np.abs(p - flat.probability)[settled]  # the flat map mostly says the same there
    assert agree.mean() < 0.2
