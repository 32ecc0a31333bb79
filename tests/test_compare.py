"""`competency compare`: every agent's P(success) from the same starts with the same seeds,
paired differences, and the agent to send by the highest lower bound."""

import numpy as np
import pytest

import competency as cp
from competency.compare import compare, paired_difference, wilson
from competency.errors import InputError
from competency.outcomes import interval


class Idle:
    """A deliberately weak agent: it does nothing."""

    name = "idle"
    deterministic = True

    def reset(self, s0, task=None):
        return None

    def act(self, carry, obs):
        return None, obs[:, :1] * 0


def test_wilson_is_the_statement_interval():
    low, high = wilson(np.array([0, 7, 20]), 20)
    for k, lo, hi in zip([0, 7, 20], low, high, strict=True):
        assert (lo, hi) == pytest.approx(interval(k, 20))


def test_paired_differences_cancel_what_the_pairs_share():
    rng = np.random.default_rng(0)
    a = rng.random((1, 200)) < 0.6
    same = paired_difference(a, a)
    assert same[0][0] == 0 and -0.01 < same[1][0] <= 0 <= same[2][0] < 0.01  # nearly no doubt
    b = a.copy()
    b[0, :20] = False  # b fails on 20 more samples, everything else shared
    d, low, high = paired_difference(a, b)
    unpaired = np.array(wilson(a.sum(1), 200)) - np.array(wilson(b.sum(1), 200))[::-1]
    assert d[0] == pytest.approx((a.sum() - b.sum()) / 200) and low[0] > 0
    assert high[0] - low[0] < unpaired[1, 0] - unpaired[0, 0]  # narrower than side by side
    never, always = np.zeros((1, 50), bool), np.ones((1, 50), bool)
    d, low, high = paired_difference(always, never)
    assert d[0] == 1 and 0.85 < low[0] < 1 and high[0] == 1


def test_the_agent_to_send_is_the_one_that_succeeds(true_model):
    task = cp.get_task("cartpole-deterministic")
    s0, _ = task.instances(np.arange(6))
    agents = {"idle": Idle(), "lqr": task.make_agent("lqr")}
    c = compare(true_model, task, agents, s0, n_samples=5)
    assert c.successes.shape == (2, 6, 5) and c.agents == ("idle", "lqr")
    real = {n: cp.met(task.success, cp.rollout(task.make_env(), a, np.arange(6), task.horizon))
            for n, a in agents.items()}  # fmt: skip
    for g, name in enumerate(c.agents):  # a perfect model of a deterministic world
        assert np.array_equal(c.probability[g], real[name].astype(float))
    assert real["lqr"].any() and not real["idle"].any()
    # the LQR where it holds the pole; where neither does, a tie: the agent given first
    assert np.array_equal(c.choice, real["lqr"].astype(int))
    lines = c.lines(int(np.argmax(real["lqr"])))
    assert lines[0].startswith("idle: 0% (95% interval 0%-")
    assert lines[-1].startswith("send lqr: +100% over idle") and "measurably better" in lines[-1]


def test_bad_compare_input_is_one_line(true_model):
    task = cp.get_task("cartpole-deterministic")
    s0, _ = task.instances(np.arange(2))
    with pytest.raises(InputError, match="at least one agent"):
        compare(true_model, task, {}, s0)
    with pytest.raises(InputError, match=r"confidence must lie in \(0, 1\)"):
        compare(true_model, task, {"idle": Idle()}, s0, confidence=1.0)


def test_compare_on_the_command_line(trained, tmp_path, capsys, monkeypatch):
    from conftest import cli_run

    (tmp_path / "my_agents.py").write_text(
        "import torch\n\ndef idle(obs):\n    return obs[:, :1] * 0\n"
    )
    monkeypatch.chdir(tmp_path)
    path = trained["mlp"].save(tmp_path / "mlp.pt")
    code, out, err = cli_run(capsys, monkeypatch, "compare", path, "--agent", "lqr", "--policy",
                             "my_agents:idle", "--preset", "tiny", "--starts", "3",
                             "--samples", "4")  # fmt: skip
    assert code == 0, err
    assert out.count("  lqr: ") == 3 and out.count("  idle: ") == 3 and "send " in out
    assert "lqr: mean P(success)" in out and "idle: mean P(success)" in out
    for args, message in [
        (["--agent", "lqr"], "at least two agents"),
        (["--agent", "lqr", "--agent", "juggler"], "juggler"),
        (["--agent", "lqr", "--policy", "my_agents:nothing"], "has no attribute 'nothing'"),
        (["--agent", "lqr", "--agent", "mpc", "--confidence", "2"], "in (0, 1)"),
    ]:
        code, out, err = cli_run(capsys, monkeypatch, "compare", path, "--preset", "tiny", *args)
        assert code == 1 and len(err.strip().splitlines()) == 1 and message in err
