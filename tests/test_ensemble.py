"""Ensembles of world models: TS-inf members, seeds, checkpoints, resume, the epistemic share."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file

import competency as cp
from competency.models import Ensemble
from competency.seeds import member_seed
from competency.types import Forecast
from conftest import train_killed_after


@pytest.fixture(scope="module")
def ensembles(data, tiny):
    """A tiny trained ensemble of three of each kind the forecast steps differently."""
    out = {}
    for kind in ("rvae", "rnn", "mlp"):
        ens = cp.make_model(kind, data, tiny.model_config(kind), seed=0, ensemble=3)
        cp.train(ens, data, tiny.train, seed=0, progress=False)
        out[kind] = ens
    return out


def test_each_sample_keeps_one_member_for_its_whole_trajectory(ensembles, data, task):
    """TS-inf: with deterministic members (the RNN) and a deterministic agent, sample j of
    instance b is exactly member (b N + j) mod E's own forecast."""
    ens, agent = ensembles["rnn"], task.make_agent()
    s0 = data.obs[:4, 0]
    fc = cp.forecast(ens, agent, s0, 25, 5, seed=0)
    assert fc.members.tolist() == (np.arange(20) % 3).reshape(4, 5).tolist()
    own = [cp.forecast(m, agent, s0, 25, 1, seed=0).obs[:, 0] for m in ens.members]
    for b in range(4):
        for j in range(5):
            np.testing.assert_allclose(fc.obs[b, j], own[fc.members[b, j]][b], atol=1e-5)
    # the members differ, so the samples of one instance do too
    assert np.abs(own[0] - own[1]).max() > 1e-3


def test_member_assignment_survives_chunking(ensembles, data, task):
    """The chunk size is rounded to a multiple of E: a sample's member does not depend on it."""
    ens, agent = ensembles["rnn"], task.make_agent()
    a = cp.forecast(ens, agent, data.obs[:4, 0], 10, 5, seed=0)
    b = cp.forecast(ens, agent, data.obs[:4, 0], 10, 5, seed=0, chunk_size=7)
    np.testing.assert_allclose(a.obs, b.obs, atol=1e-5)


@pytest.mark.parametrize("kind", ["rvae", "mlp"])
def test_ensemble_forecasts_repeat_bit_for_bit_and_differ_by_seed(ensembles, data, task, kind):
    ens, agent = ensembles[kind], task.make_agent()
    a = cp.forecast(ens, agent, data.obs[:3, 0], 15, 6, seed=4)
    b = cp.forecast(ens, agent, data.obs[:3, 0], 15, 6, seed=4)
    c = cp.forecast(ens, agent, data.obs[:3, 0], 15, 6, seed=5)
    assert np.array_equal(a.obs, b.obs)
    assert not np.array_equal(a.obs, c.obs)


def test_members_start_from_their_own_seeds_and_the_first_is_the_single_model(data, tiny):
    one = cp.make_model("mlp", data, tiny.mlp, seed=3)
    ens = cp.make_model("mlp", data, tiny.mlp, seed=3, ensemble=3)
    again = cp.make_model("mlp", data, tiny.mlp, seed=3, ensemble=3)
    for a, b in zip(one.parameters(), ens.members[0].parameters(), strict=True):
        assert torch.equal(a, b)
    for a, b in zip(ens.parameters(), again.parameters(), strict=True):
        assert torch.equal(a, b)
    first, second = (next(m.parameters()) for m in ens.members[:2])
    assert not torch.equal(first, second)
    assert len({member_seed(3, i) for i in range(10)}) == 10


def test_a_seed_only_ensembles_first_member_trains_as_the_single_model(data, tiny):
    """Without a bootstrap member 0 sees what the single model sees, batch for batch."""
    one = cp.make_model("mlp", data, tiny.mlp, seed=3)
    ens = cp.make_model("mlp", data, tiny.mlp, seed=3, ensemble=2)
    for model in (one, ens):
        cp.train(model, data, tiny.train, epochs=1, seed=3, progress=False)
    assert not ens.bootstrap
    for a, b in zip(one.parameters(), ens.members[0].parameters(), strict=True):
        assert torch.equal(a, b)
    pairs = zip(one.parameters(), ens.members[1].parameters(), strict=True)
    assert not all(torch.equal(a, b) for a, b in pairs)


def test_members_train_on_their_own_bootstrap(data, tiny):
    """Members see different resamples: trained alike from the same weights, they differ."""
    ens = cp.make_model("mlp", data, tiny.mlp, seed=0, ensemble=2, bootstrap=True)
    ens.members[1].load_state_dict(ens.members[0].state_dict())
    cp.train(ens, data, tiny.train, epochs=1, seed=0, progress=False)
    a, b = (next(m.parameters()) for m in ens.members)
    assert not torch.equal(a, b)


def test_an_ensemble_checkpoint_round_trips_and_a_bad_one_is_refused(
    ensembles, data, task, tmp_path
):
    ens, agent = ensembles["rvae"], task.make_agent()
    path = ens.save(tmp_path / "ens.pt")
    back = cp.load_model(path, env_id=task.env_id)
    assert isinstance(back, Ensemble) and back.n_members == 3 and back.name == "rvae-x3"
    a = cp.forecast(ens, agent, data.obs[:2, 0], 10, 6, seed=1)
    b = cp.forecast(back, agent, data.obs[:2, 0], 10, 6, seed=1)
    assert np.array_equal(a.obs, b.obs)
    tensors = load_file(str(path))
    from safetensors import safe_open

    with safe_open(str(path), framework="pt") as f:
        header = json.loads(f.metadata()["competency"])
    header.pop("sha256")  # edited below: as if written before checkpoints had one
    for bad in (0, "three", 4):
        save_file(
            tensors,
            str(tmp_path / "bad.pt"),
            {"competency": json.dumps({**header, "ensemble": bad})},
        )
        with pytest.raises(cp.FileFormatError, match="does not match a rvae model"):
            cp.load_model(tmp_path / "bad.pt")


def test_a_killed_ensemble_training_resumes_as_an_unbroken_run(data, tiny, tmp_path, monkeypatch):
    """Killed in the second member's first epoch, the resumed run keeps the first member
    and ends with exactly the weights of a run that was never stopped."""
    config = replace(tiny.train, patience=10)

    def fresh():
        return cp.make_model("mlp", data, tiny.mlp, seed=0, ensemble=3)

    unbroken = fresh()
    cp.train(unbroken, data, config, epochs=2, seed=0, progress=False)
    state = tmp_path / "state"
    # killed after member 0's two epochs and member 1's first
    train_killed_after(
        monkeypatch,
        3,
        lambda: cp.train(fresh(), data, config, epochs=2, seed=0, progress=False, state_path=state),
    )
    resumed = fresh()
    cp.train(resumed, data, config, epochs=2, seed=0, progress=False, state_path=state, resume=True)
    for a, b in zip(unbroken.parameters(), resumed.parameters(), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    single = cp.make_model("mlp", data, tiny.mlp, seed=0)
    with pytest.raises(cp.InputError, match="another training run"):
        cp.train(
            single, data, config, epochs=2, seed=0, progress=False, state_path=state, resume=True
        )


@pytest.mark.parametrize("bad", [0, -2, 1.5, True])
def test_an_ensemble_of_fewer_than_one_member_is_refused(data, tiny, bad):
    with pytest.raises(cp.InputError, match="at least one member"):
        cp.make_model("mlp", data, tiny.mlp, ensemble=bad)


def test_the_variance_splits_into_aleatoric_and_epistemic_shares(data, task):
    """By hand: member 0 meets the criterion in 3 of its 4 samples, member 1 in 1 of 4."""
    hits = np.array([[1, 1, 1, 0, 1, 0, 0, 0]], bool)  # samples of members 0,1,0,1,...
    obs = np.zeros((1, 8, 2, 1), np.float32)
    obs[0, :, 1, 0] = hits[0]
    fc = cp.Forecast(obs, np.zeros((1, 8, 1, 1), np.float32), "x", {}, np.arange(8)[None] % 2)
    crit = cp.Criterion("up", lambda o, a: o[..., -1, 0] > 0.5, "it ends up")
    u = cp.uncertainty(fc, crit)
    # member 0: samples 0,2,4,6 -> 1,1,1,0 (3/4); member 1: samples 1,3,5,7 -> 1,0,0,0 (1/4)
    np.testing.assert_allclose(u.members, [[0.75, 0.25]])
    np.testing.assert_allclose(u.probability, [0.5])
    np.testing.assert_allclose(u.aleatoric, [0.1875])
    np.testing.assert_allclose(u.epistemic, [0.0625])
    np.testing.assert_allclose(u.total, [0.25])  # p (1 - p)
    np.testing.assert_allclose(u.epistemic_share, [0.25])
    # each member's p from 4 samples: its variance p (1 - p) / 3 = 0.0625, times w (1 - w)
    np.testing.assert_allclose(u.sampling, [2 * 0.25 * 0.0625])
    np.testing.assert_allclose(u.beyond_sampling, [0.0625 - 0.03125])
    text = str(cp.statements(fc, crit)[0])
    assert "50% confidence" in text and "the 2 models disagree: 25-75%" in text
    single = cp.Forecast(obs, fc.actions, "x", {})
    assert cp.uncertainty(single, crit).epistemic.tolist() == [0.0]
    assert "disagree" not in str(cp.statements(single, crit)[0])


def test_an_ensemble_is_named_like_a_kind(data, tiny):
    ens = cp.make_model("mlp-x2", data, tiny.mlp)
    assert isinstance(ens, Ensemble) and ens.n_members == 2 and ens.name == "mlp-x2"
    with pytest.raises(cp.UnknownNameError, match="unknown model 'gp-x3'"):
        cp.make_model("gp-x3", data)
    with pytest.raises(cp.InputError, match="at least one member"):
        cp.make_model("mlp-x0", data)
    with pytest.raises(cp.InputError, match="an ensemble of 2, not 3"):
        cp.make_model("mlp-x2", data, ensemble=3)


TIME = cp.Outcome("time_to_target", lambda o, a: o[..., -1, 0], "s", "time to the target")


@pytest.mark.parametrize(
    ("samples", "text", "expected"),
    [
        # margins 8 - x: 3, 1, -2 -> UPM (3 + 1) / 3, LPM 2 / 3 -> (4 - 2) / (4 + 2)
        ([5.0, 7.0, 10.0], "time_to_target<=8", 1 / 3),
        # never (inf) counts as the bound |z*| = 8: UPM 6 / 2, LPM 8 / 2 -> (6 - 8) / 14
        ([2.0, np.inf], "time_to_target<=8", -1 / 7),
        ([1.0, 2.0], "time_to_target<=8", 1.0),  # LPM 0
        ([9.0, np.inf], "time_to_target<=8", -1.0),  # UPM 0
        # >=: margins x - 4: 2, -1, -1 -> (2 - 2) / 4
        ([6.0, 3.0, 3.0], "time_to_target>=4", 0.0),
        ([8.0, 8.0], "time_to_target<=8", 1.0),  # at the standard: met
        ([8.0, 8.0], "time_to_target<8", -1.0),  # at the standard: missed
        # z* = 0 bounds margins by 1: x = -3 -> 1 (bounded), x = 0.5 -> -0.5
        ([-3.0, 0.5], "time_to_target<=0", (1 - 0.5) / 1.5),
    ],
)
def test_outcome_assessment_matches_the_hand_computed_values(samples, text, expected):
    std = cp.parse_standard(text, [TIME])
    oa = cp.outcome_assessment(np.array([samples]), std)
    np.testing.assert_allclose(oa, [expected])
    # the logistic form FaMSeC writes equals the ratio form where both moments are positive
    if -1 < expected < 1 and expected != 0:
        ratio = (1 + expected) / (1 - expected)  # UPM / LPM
        np.testing.assert_allclose(2 / (1 + np.exp(-np.log(ratio))) - 1, expected)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("speed<=3", "unknown outcome 'speed'"),
        ("time_to_target=<8", "a standard reads"),
        ("time_to_target<=", "a standard reads"),
        ("time_to_target<=fast", "must be a number"),
        ("time_to_target<=nan", "must be finite"),
    ],
)
def test_a_bad_standard_is_a_one_line_error(text, message):
    with pytest.raises(cp.CompetencyError, match=message):
        cp.parse_standard(text, [TIME])


def test_trust_sees_a_forecast_leave_the_training_data(ensembles, data, task, tmp_path):
    """Starts at ten times the data's velocities leave it; the data's own starts stay."""
    from competency.trust import has_support, trust

    model = cp.load_model(ensembles["mlp"].save(tmp_path / "m.pt"))  # the support is saved
    assert has_support(model)
    agent = task.make_agent()
    inside = data.obs[:6, 0]
    outside = inside.copy()
    outside[:, [1, 3]] = 10 * np.abs(data.obs[:, :, [1, 3]]).max((0, 1))
    fc_in = cp.forecast(model, agent, inside, 20, 8, seed=0)
    fc_out = cp.forecast(model, agent, outside, 20, 8, seed=0)
    t_in, t_out = trust(model, fc_in, task.dt), trust(model, fc_out, task.dt)
    assert t_out.score.min() > t_in.score.max()
    assert t_out.low.all() and not t_in.low.any()
    assert t_out.leaves_at.tolist() == [0.0] * 6  # off the data from the first step
    assert t_out.warning(0) == "low trust: the forecast leaves the training data at t = 0.0 s"
    assert t_in.warning(0) == ""


def test_trust_sees_an_ensembles_members_disagree_beyond_their_sampling(data, tiny):
    """Instance 0: member 0's 50 forecasts all succeed, member 1's all fail (std 0.5 of p);
    instance 1: both succeed half the time (no spread beyond sampling). A model that keeps
    no support is still checked for disagreement, and says so in one warning."""
    from competency.trust import DISAGREE, trust, warning_for

    model = cp.make_model("mlp", data, tiny.mlp)  # untrained: no support kept
    N, T = 100, 3
    members = np.tile(np.arange(N) % 2, (2, 1))  # TS-inf rows: member r mod E
    final = np.zeros((2, N))
    final[0] = members[0] == 0
    final[1] = np.arange(N) % 4 < 2  # half of each member's samples
    obs = np.zeros((2, N, T + 1, 4), np.float32)
    obs[:, :, -1, 0] = final
    fc = Forecast(obs, np.zeros((2, N, T, 1), np.float32), "mlp-x2", members=members)
    ends_right = cp.Criterion("ends right", lambda o, a: o[..., -1, 0] > 0.5, "ends right")
    t = trust(model, fc, 0.02, ends_right)
    assert t.disagreement[0] == pytest.approx(np.sqrt(0.25 - 0.0), abs=1e-9)
    assert t.disagreement[1] < DISAGREE
    assert t.low.tolist() == [True, False]
    assert t.warning(0) == "low trust: the 2 models disagree (std 0.50 of p beyond sampling)"
    assert warning_for(model, fc, 0.02, 1, ends_right) == ""
    single = Forecast(obs, fc.actions, "mlp")
    assert warning_for(model, single, 0.02, 0, ends_right) == ""  # nothing to check


def test_trust_of_a_model_without_its_datas_support_is_a_one_line_error(data, tiny, task):
    from competency.trust import trust

    model = cp.make_model("mlp", data, tiny.mlp)  # untrained: no support kept
    fc = cp.forecast(model, task.make_agent(), data.obs[:2, 0], 5, 2, seed=0)
    with pytest.raises(cp.InputError, match="keeps no sample of its training data"):
        trust(model, fc, task.dt)


def test_reports_give_an_ensembles_epistemic_share(data, tiny, tmp_path):
    from competency.evaluate import epistemic_share
    from competency.experiment import prepare, run_variant
    from competency.report import results
    from competency.stages import Stages

    members = np.array([[0.75, 0.25], [0.5, 0.5]])  # 1000 forecasts each: little noise
    noise = 0.5 * 0.1875 / 999 + 0.5 * 0.25 / 999  # (1 - 1/E) p (1 - p) / (n - 1), summed
    np.testing.assert_allclose(epistemic_share(members, 2000), (0.0625 - noise) / 0.5)
    assert epistemic_share(members, 8) == 0.0  # 4 forecasts each: all of it sampling noise
    setup = prepare("cartpole-stochastic", tiny, Stages(tmp_path), kinds=("mlp", "mlp-x2"))
    ev = run_variant(setup, Stages(tmp_path)).evaluation
    assert ev.scores["mlp"].epistemic_share is None
    share = ev.scores["mlp-x2"].epistemic_share
    assert 0 <= share <= 1
    assert results(ev)["models"]["mlp-x2"]["epistemic_share"] == share
