"""Where, when and which in an evaluation's report: a map, monitored runs and the task's
agents compared, rendered as Markdown sections with their figures."""

import competency as cp
from competency.overview import map_dims, overview, sizes
from competency.report.where import overview_sections


def test_an_overview_of_the_mpc_agent_compares_it_with_the_lqr(trained, tiny, tmp_path):
    task, model = cp.get_task("cartpole-stochastic"), trained["mlp"]
    mpc = task.make_agent("mpc", trained["rnn"], tiny.mpc)
    ov = overview(model, task, "mpc", mpc, tiny)
    n = sizes(tiny)
    assert ov.map.probability.shape == (n.grid, n.grid) and len(ov.map.checks) == n.checks
    assert ov.map.x_name == "pole angle (rad)"  # CartPole's chosen pair
    assert ov.comparison.agents == ("mpc", "lqr")
    assert ov.comparison.successes.shape == (2, n.starts, n.samples)
    md = "\n\n".join(overview_sections(ov, task, tmp_path))
    assert "## Where the agent is competent" in md and "![map](map.png)" in md
    assert "## Which agent to send" in md and "| lqr | " in md and "send " in md
    if ov.threshold is not None:  # a monitor needs 9 successful calibration runs
        assert "## Is it still on track? Monitored runs" in md
        assert 1 <= len(ov.watched) <= 3 and (tmp_path / "monitor.png").stat().st_size > 5000
    else:
        assert "No monitor here: alpha = 0.1 needs at least 9 successful real runs" in md
    assert (tmp_path / "map.png").stat().st_size > 5000


def test_without_a_second_agent_the_report_says_how_to_compare(trained, tiny, tmp_path):
    task = cp.get_task("cartpole-stochastic")
    ov = overview(trained["mlp"], task, "lqr", task.make_agent("lqr"), tiny)
    assert ov.comparison is None and "competency compare" in ov.why["compare"]
    assert ov.threshold is not None and ov.watched  # the LQR holds most starts up
    md = "\n\n".join(overview_sections(ov, task, tmp_path))
    assert "has no other agent that runs without a planner" in md


def test_the_map_of_a_task_without_a_chosen_pair_spans_the_widest_starts():
    task = cp.get_task("pusher-stochastic")
    x, y = map_dims(task, 23)
    s0, _ = task.instances(range(1_000_000, 1_000_200))
    spread = s0.std(0)
    assert spread[x] >= spread[y] >= sorted(spread)[-2] - 1e-12


def test_evaluates_report_shows_the_map_the_monitored_runs_and_the_agents(trained, tmp_path):
    from conftest import competency

    paths = [str(trained[k].save(tmp_path / f"{k}.pt")) for k in ("rvae", "rnn", "mlp")]
    planner = str(trained["rnn"].save(tmp_path / "planner.pt"))
    given = [a for p in paths for a in ("--model", p)]
    sizes = ["--preset", "tiny", "--instances", "3", "--real", "2"]
    r = competency("evaluate", *sizes, *given, "--agent", "mpc", "--planner", planner, "--out",
                   "rep", cwd=tmp_path)  # fmt: skip
    assert r.returncode == 0, r.stderr
    report = (tmp_path / "rep" / "report.md").read_text()
    for heading in ("## Where the agent is competent", "## Which agent to send"):
        assert heading in report
    assert "| mpc | " in report and "| lqr | " in report and (tmp_path / "rep" / "map.png").exists()
    assert "## Is it still on track?" in report
    html = (tmp_path / "rep" / "report.html").read_text()
    assert "Which agent to send" in html and html.count("data:image/png;base64,") >= 3
    r = competency("evaluate", "--preset", "tiny", *given, "--instances", "3", "--real", "2",
                   "--out", "plain", "--no-overview", cwd=tmp_path)  # fmt: skip
    assert (
        r.returncode == 0 and "## Which agent" not in (tmp_path / "plain" / "report.md").read_text()
    )


def test_map_monitor_and_compare_take_a_task_of_ones_own(tmp_path):
    from pathlib import Path

    from conftest import competency

    readme = (Path(__file__).parents[1] / "README.md").read_text()
    block = readme.split("<!-- user task: start -->")[1].split("<!-- user task: end -->")[0]
    (tmp_path / "my_task.py").write_text(
        block.split("```python\n")[1].split("```")[0]
        + "\n\ndef idle(obs):\n    return obs[:, :1] * 0\n"
    )
    task, tiny = ("--task", "my_task:pendulum"), ("--preset", "tiny")
    for args in [
        ("collect", *task, "--out", "p.npz", *tiny),
        ("train", "p.npz", "--model", "mlp", "--out", "p.pt", *tiny),
    ]:
        assert competency(*args, cwd=tmp_path).returncode == 0
    r = competency("map", "p.pt", *task, *tiny, "--x", "0", "--y", "2", "--grid", "3",
                   "--samples", "2", "--checks", "0", "--out", "m.png", cwd=tmp_path)  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert "3 x 3 cells" in r.stdout and (tmp_path / "m.png").exists()
    r = competency("monitor", "p.pt", *task, *tiny, "--alpha", "0.5", "--calibration", "8",
                   "--runs", "2", "--samples", "2", "--particles", "2", cwd=tmp_path)  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert r.stdout.count("real outcome: ") == 2
    r = competency("compare", "p.pt", *task, *tiny, "--agent", "pd", "--policy", "my_task:idle",
                   "--starts", "2", "--samples", "2", cwd=tmp_path)  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert "pd: mean P(success)" in r.stdout and "idle: mean P(success)" in r.stdout
