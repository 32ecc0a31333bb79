"""The three world models behind one protocol: shapes, training, checkpoints."""

import json
import pathlib
from dataclasses import replace

import numpy as np
import pytest
import torch

import competency as cp
from competency.models.base import Batch
from conftest import KINDS, train_killed_after


@pytest.mark.parametrize("kind", KINDS)
def test_step_shapes_and_dims_from_data(kind, data, tiny):
    m = cp.make_model(kind, data, tiny.model_config(kind))
    assert (m.state_dim, m.action_dim) == (4, 1)
    s0 = torch.as_tensor(data.obs[:7, 0])
    state = m.init_state(s0)
    state, s1 = m.step(state, torch.zeros(7, 1), torch.Generator().manual_seed(0))
    assert s1.shape == (7, 4) and torch.isfinite(s1).all()


@pytest.mark.parametrize("kind", KINDS)
def test_training_lowers_validation_loss_and_keeps_the_best(kind, data, tiny):
    m = cp.make_model(kind, data, tiny.model_config(kind), seed=0)
    result = cp.train(m, data, tiny.train, epochs=4, seed=0, progress=False)
    vals = [row["val"] for row in result.history]
    assert vals[-1] < vals[0]
    assert result.best_val == pytest.approx(
        min(v for r, v in zip(result.history, vals, strict=True) if r["epoch"] >= result.best_epoch)
    )
    batch = Batch(
        torch.as_tensor(data.obs),
        torch.as_tensor(data.actions),
        torch.ones(data.n_episodes, data.horizon),
    )
    loss, metrics = m.loss(batch, 1.0, torch.Generator().manual_seed(0))
    assert torch.isfinite(loss) and all(np.isfinite(v) for v in metrics.values())


@pytest.mark.parametrize("kind", KINDS)
def test_same_seed_gives_identical_training(kind, data, tiny):
    def run():
        m = cp.make_model(kind, data, tiny.model_config(kind), seed=3)
        cp.train(m, data, tiny.train, epochs=2, seed=3, progress=False)
        return torch.cat([p.flatten() for p in m.parameters()])

    torch.testing.assert_close(run(), run(), rtol=0, atol=0)


def test_the_rvae_decoder_noise_follows_the_state():
    """Where one state dim is noisy only while another is positive (an arm that moves the
    ball only when it touches it), the RVAE's one-step forecasts spread there and stay put
    elsewhere: its std is a function of the step's state and action (models/rvae.py). Under
    beta-NLL, whose weight on a term falls with its std, the noiseless side's std shrinks
    towards 0 more slowly: after 30 epochs it is about a tenth of the noisy side's."""
    m = _contact_model()
    s0 = torch.tensor([[0.5, 0.0], [-0.5, 0.0]]).repeat(100, 1)
    with torch.no_grad():
        _, nxt = m.step(m.init_state(s0), torch.zeros(200, 1), torch.Generator().manual_seed(0))
    noisy, quiet = nxt[:, 1].reshape(100, 2).std(0).tolist()
    assert 0.15 < noisy < 0.6 and quiet < noisy / 5


def _contact_data() -> cp.Trajectories:
    """Dim 1 (a ball) moves by N(0, 0.3^2) while dim 0 (an arm, clipped to [-1, 1]) is
    positive, and otherwise stays exactly where it is: on about half the steps."""
    rng = np.random.default_rng(0)
    E, T = 300, 10
    obs = np.zeros((E, T + 1, 2), np.float32)
    actions = rng.uniform(-1, 1, (E, T, 1)).astype(np.float32)
    obs[:, 0, 0] = rng.uniform(-1, 1, E)
    for t in range(T):
        x = obs[:, t, 0]
        obs[:, t + 1, 0] = np.clip(x + 0.5 * actions[:, t, 0], -1, 1)  # crosses 0 often
        obs[:, t + 1, 1] = obs[:, t, 1] + np.where(x > 0, 0.3, 0.0) * rng.standard_normal(E)
    meta = {"env_id": "synthetic", "action_low": [-1.0], "action_high": [1.0]}
    return cp.Trajectories(obs, actions, np.full(E, T), meta)


def _contact_model() -> cp.models.RecurrentVAE:
    data = _contact_data()
    config = cp.models.RVAEConfig(hidden=32, layers=2, episode_latent=2, step_latent=2)
    m = cp.make_model("rvae", data, config, seed=0)
    cp.train(m, data, cp.models.TrainConfig(epochs=30, batch_size=16, patience=30), progress=False)
    return m


def test_the_data_name_the_dims_that_stand_still(data):
    """`ModelInfo.still`: the dims whose change is nil on at least 5% of the real steps."""
    from competency.models.base import ModelInfo

    # the ball lies still on half the steps, the arm at its clip on 6%
    assert ModelInfo.from_data(_contact_data()).still == (0, 1)
    assert ModelInfo.from_data(data).still == ()  # CartPole never stands still


def test_the_still_share_counts_real_steps_only():
    """An episode that ended early is padded with its last observation, which would look
    still: the padding does not count."""
    from competency.models.base import ModelInfo

    rng = np.random.default_rng(0)
    E, T = 40, 10
    obs = rng.standard_normal((E, T + 1, 2)).astype(np.float32)
    lengths = np.full(E, T)
    lengths[:20] = 2  # half the episodes end after 2 steps, padded for the other 8
    for e in range(20):
        obs[e, 3:] = obs[e, 2]
    meta = {"env_id": "synthetic", "action_low": [-1.0], "action_high": [1.0]}
    data = cp.Trajectories(obs, np.zeros((E, T, 1), np.float32), lengths, meta)
    assert ModelInfo.from_data(data).still == ()  # 160 padded steps of 400 are not still ones


def test_still_dims_are_checked_and_a_bad_checkpoint_is_one_line(tmp_path):
    from safetensors import safe_open
    from safetensors.torch import save_file

    from competency.models.base import ModelInfo

    for bad in ((5,), (1, 1), (1, 0), (-1,)):
        with pytest.raises(cp.InputError, match="still dims must be distinct state dims"):
            ModelInfo("synthetic", 2, 1, (-1.0,), (1.0,), still=bad)
    m = _contact_model()
    with safe_open(str(m.save(tmp_path / "m.pt")), framework="pt") as f:
        header = json.loads(f.metadata()["competency"])
        header.pop("sha256")  # edited below: as if written before checkpoints had one
        tensors = {k: f.get_tensor(k) for k in f.keys()}  # noqa: SIM118
    header["info"]["still"] = [5]
    save_file(tensors, str(tmp_path / "bad.pt"), metadata={"competency": json.dumps(header)})
    with pytest.raises(cp.FileFormatError, match="bad.pt does not match a rvae model: still"):
        cp.load_model(tmp_path / "bad.pt")


def test_the_rvae_forecasts_a_still_dim_exactly_still_where_the_data_do():
    """Where the ball lies still in the data it stays exactly put in the RVAE's forecasts,
    and where it moves it moves as before."""
    m = _contact_model()
    assert m.info.still == (0, 1) and m.decoder[-1].out_features == 2 * 2 + 2
    s0 = torch.tensor([[0.5, 0.0], [-0.5, 0.0]]).repeat(200, 1)
    with torch.no_grad():
        _, nxt = m.step(m.init_state(s0), torch.zeros(400, 1), torch.Generator().manual_seed(0))
        _, mode = m.step(m.init_state(s0[:2]), torch.zeros(2, 1), None)
    put = (nxt[:, 1] == 0).reshape(200, 2).float().mean(0)
    assert put[1] > 0.95 and put[0] < 0.1  # still where the arm is away, moving where not
    assert 0.15 < nxt[0::2, 1].std() < 0.6
    assert mode[1, 1] == 0 and mode[0, 1] != 0  # the deterministic mode takes the likelier


def test_still_dims_stay_together_each_with_its_own_probability():
    """`draw_stays`: one uniform per row, so each dim keeps its probability and a dim less
    likely to stay never stays while a likelier one moves (drawn dim by dim: 9% of rows)."""
    from competency.models.rvae import draw_stays

    p = torch.tensor([[0.3, 0.7]]).repeat(20000, 1)
    put = draw_stays(p, torch.Generator().manual_seed(0))
    assert abs(put[:, 0].float().mean() - 0.3) < 0.02 and abs(put[:, 1].float().mean() - 0.7) < 0.02
    assert not (put[:, 0] & ~put[:, 1]).any()
    assert draw_stays(p[:1], None).tolist() == [[False, True]]  # the deterministic mode


def test_an_unknown_decoder_std_form_of_the_paper_rvae_is_one_line():
    with pytest.raises(cp.UnknownNameError, match="unknown decoder std form 'hidden'"):
        cp.models.PaperRVAEConfig(std="hidden")


def test_bad_rvae_sizes_are_one_line():
    with pytest.raises(cp.InputError, match="bad rvae sizes: hidden 0"):
        cp.models.RVAEConfig(hidden=0)
    with pytest.raises(cp.InputError, match="rvae nll_beta must lie in \\[0, 1\\], got 1.5"):
        cp.models.RVAEConfig(nll_beta=1.5)
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(cp.InputError, match="rvae residual_clip must be >= 0 and finite"):
            cp.models.RVAEConfig(residual_clip=bad)


def test_the_inference_gru_reads_residuals_clipped_at_residual_clip(data, tiny):
    """One step the base did not see coming (a change of 1000 data stds) reaches the GRU as
    ``residual_clip`` stds, and its square as ``residual_clip^2``; the GRU reads those
    features alone, not the step beside them."""
    m = cp.make_model("rvae", data, replace(tiny.rvae, residual_clip=2.0))
    batch = Batch(
        torch.as_tensor(data.obs[:2]), torch.as_tensor(data.actions[:2]), torch.ones(2, 20)
    )
    x, xd, _ = m._inputs(batch)
    xd[0, 5, x.shape[-1]] = 1000.0  # dim 0 of step 5's change
    feats, _ = m._features(x, xd)
    S, A = m.info.state_dim, m.info.action_dim
    assert feats.shape[-1] == S * (2 + A) == m.encoder.input_size
    r = feats[..., :S]
    assert r.abs().max() <= 2.0 and r[0, 5, 0] == 2.0
    assert feats[0, 5, S] == 4.0  # r^2


def test_beta_nll_weights_are_detached_powers_of_the_std_with_mean_one_over_real_steps():
    from competency.models._nn import beta_nll_weight

    std = torch.tensor([[[0.1, 0.4], [0.2, 0.2], [9.0, 9.0]]], requires_grad=True)  # [1, 3, 2]
    mask = torch.tensor([[1.0, 1.0, 0.0]])  # the third step is padding
    w = beta_nll_weight(std, 0.5, mask)
    assert not w.requires_grad
    torch.testing.assert_close(w[0, :2], torch.tensor([[0.1, 0.4], [0.2, 0.2]]) / 0.225)
    assert (w[0, :2].mean() - 1).abs() < 1e-6


def test_the_rvae_trains_on_beta_nll_and_validates_on_the_plain_elbo(data, tiny):
    """The same weights score the same in eval mode (validation, early stopping) whatever
    ``nll_beta``; in training mode beta-NLL reweighs the terms."""
    plain = cp.make_model("rvae", data, replace(tiny.rvae, nll_beta=0.0), seed=0)
    weighted = cp.make_model("rvae", data, replace(tiny.rvae, nll_beta=0.5), seed=0)
    weighted.load_state_dict(plain.state_dict())
    batch = Batch(
        torch.as_tensor(data.obs[:8]), torch.as_tensor(data.actions[:8]), torch.ones(8, 20)
    )

    def loss(m, train):
        m.train(train)
        return m.loss(batch, 1.0, torch.Generator().manual_seed(0))[0].item()

    assert loss(plain, False) == pytest.approx(loss(weighted, False), abs=1e-6)
    assert abs(loss(plain, True) - loss(weighted, True)) > 1e-3


def test_the_gaussian_kl_from_a_learned_prior_matches_the_closed_form():
    from competency.models._nn import gaussian_kl

    mu, log_std = torch.tensor([[0.5, -1.0]]), torch.tensor([[0.0, np.log(2.0)]])
    p_mu, p_log_std = torch.tensor([[0.0, 1.0]]), torch.tensor([[np.log(0.5), 0.0]])
    # per dim: log(sp / sq) + (sq^2 + (mq - mp)^2) / (2 sp^2) - 1/2
    by_hand = (np.log(0.5) + (1 + 0.25) / 0.5 - 0.5) + (np.log(0.5) + (4 + 4) / 2 - 0.5)
    assert gaussian_kl(mu, log_std, (p_mu, p_log_std)).item() == pytest.approx(by_hand, rel=1e-6)
    assert gaussian_kl(mu, log_std, (torch.zeros(1, 2), torch.zeros(1, 2))).item() == (
        pytest.approx(gaussian_kl(mu, log_std).item(), rel=1e-6)
    )
    assert gaussian_kl(mu, log_std, (mu, log_std)).item() == pytest.approx(0.0, abs=1e-7)


def test_the_learned_step_prior_starts_as_the_standard_normal_and_learns(data, tiny):
    """Untrained, the learned prior is exactly ``N(0, I)``; its fit trains it and nothing
    else: its loss term gives no other weight a gradient."""
    m = cp.make_model("rvae", data, tiny.rvae, seed=0)
    s0, a = torch.as_tensor(data.obs[:5, 0]), torch.as_tensor(data.actions[:5, 0])
    x = m.norm.inputs(s0, a)
    mu, log_std = m._step_prior(x, torch.zeros(5, tiny.rvae.episode_latent))
    assert mu.abs().max() == 0 and log_std.abs().max() == 0  # N(0, I)
    batch = Batch(
        torch.as_tensor(data.obs[:8]), torch.as_tensor(data.actions[:8]), torch.ones(8, 20)
    )
    m.loss(batch, 1.0, torch.Generator().manual_seed(0))[0].backward()
    assert m.step_prior[-1].weight.grad.abs().sum() > 0
    grads = {n: p.grad.clone() for n, p in m.named_parameters() if p.grad is not None}
    m.zero_grad()
    m.step_prior.requires_grad_(False)  # the loss without the prior's own gradient ...
    m.loss(batch, 1.0, torch.Generator().manual_seed(0))[0].backward()
    for name, p in m.named_parameters():  # ... gives every other weight the same one
        if not name.startswith("step_prior"):
            torch.testing.assert_close(grads[name], p.grad, rtol=0, atol=0)


def test_each_rvae_step_is_explained_by_the_latent_of_the_other_part(data, tiny):
    m = cp.make_model("rvae", data, tiny.rvae)
    first = m._in_first(torch.tensor([6, 5, 1]), 6)[..., 0]  # [3, 6]: the even steps
    assert first.tolist() == [[True, False] * 3] * 3


def test_rvae_kl_weight_is_the_elbos_from_the_start_unless_annealed(trained, data):
    m = trained["rvae"]
    assert m.beta(0.0) == m.beta(1.0) == m.config.beta == 1.0
    annealed = cp.make_model("rvae", data, replace(m.config, warmup=0.5))
    assert annealed.beta(0.0) == 0.0 and annealed.beta(0.25) == 0.5 and annealed.beta(1.0) == 1.0


def test_the_paper_rvae_kl_weight_anneals_from_zero_to_above_one(trained):
    m = trained["rvae-paper"]
    assert m.beta(0.0) == 0.0
    assert m.beta(1.0) == m.config.beta_max > 1.0


def test_mlp_recovers_a_linear_system():
    """s' = A s + B a with A, B known: a trained MLP's mean step recovers them."""
    rng = np.random.default_rng(0)
    A = np.array([[1.0, 0.05], [-0.1, 0.95]])
    B = np.array([[0.0], [0.1]])
    E, T = 200, 20
    obs = np.zeros((E, T + 1, 2))
    obs[:, 0] = rng.uniform(-1, 1, (E, 2))
    acts = rng.uniform(-1, 1, (E, T, 1))
    for t in range(T):
        obs[:, t + 1] = obs[:, t] @ A.T + acts[:, t] @ B.T
    data = cp.Trajectories(
        obs.astype(np.float32), acts.astype(np.float32), np.full(E, T), {"env_id": "linear"}
    )
    m = cp.make_model("mlp", data, hidden=64, layers=2)
    cp.train(m, data, epochs=40, seed=0, progress=False)
    s = torch.tensor([[0.5, -0.5], [-0.3, 0.8]])
    a = torch.tensor([[1.0], [-0.5]])
    with torch.no_grad():
        mean_next = m.norm.next_state(s, m.net(m.norm.inputs(s, a)).chunk(2, -1)[0])
    expected = s.numpy() @ A.T + a.numpy() @ B.T
    np.testing.assert_allclose(mean_next.numpy(), expected, atol=0.02)


@pytest.mark.parametrize("kind", KINDS)
def test_save_load_roundtrip_steps_identically(kind, trained, tmp_path):
    m = trained[kind]
    path = m.save(tmp_path / f"{kind}.pt")
    back = cp.load_model(path, env_id="competency/CartPoleContinuous-v0")
    assert back.kind == kind and back.config == m.config and back.info == m.info
    s0 = torch.zeros(3, 4)
    a = torch.full((3, 1), 0.3)
    _, x = m.step(m.init_state(s0), a, torch.Generator().manual_seed(1))
    _, y = back.step(back.init_state(s0), a, torch.Generator().manual_seed(1))
    torch.testing.assert_close(x, y, rtol=0, atol=0)


def test_checkpoint_of_another_env_is_refused(trained, tmp_path):
    path = trained["rnn"].save(tmp_path / "m.pt")
    with pytest.raises(cp.FileFormatError, match="not 'Pendulum-v1'"):
        cp.load_model(path, env_id="Pendulum-v1")


class _Exploit:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (pathlib.Path.touch, (self.marker,))


def test_crafted_pickle_checkpoint_is_refused_and_runs_nothing(tmp_path):
    marker = tmp_path / "pwned"
    path = tmp_path / "evil.pt"
    torch.save({"weights": _Exploit(marker)}, path)
    with pytest.raises(cp.FileFormatError, match="not a competency checkpoint"):
        cp.load_model(path)
    assert not marker.exists()


def test_checkpoint_of_another_format_version_is_refused(trained, tmp_path):
    from safetensors import safe_open
    from safetensors.torch import save_file

    path = trained["mlp"].save(tmp_path / "m.pt")
    with safe_open(str(path), framework="pt") as f:
        header = json.loads(f.metadata()["competency"])
        header.pop("sha256")  # edited below: as if written before checkpoints had one
        tensors = {k: f.get_tensor(k) for k in f.keys()}  # noqa: SIM118
    header["format_version"] = 0
    save_file(tensors, str(tmp_path / "old.pt"), metadata={"competency": json.dumps(header)})
    with pytest.raises(cp.FileFormatError, match="checkpoint format version 0"):
        cp.load_model(tmp_path / "old.pt")


def test_an_ensemble_with_still_dims_draws_them_per_member_and_reloads_the_same(tmp_path):
    """The still draws run inside the ensemble's vmapped step, and a saved ensemble (whose
    still dims are in its info, not its tensors) forecasts exactly as before it was saved."""
    data = _contact_data()
    config = cp.models.RVAEConfig(hidden=16, layers=2, episode_latent=2, step_latent=1)
    m = cp.make_model("rvae-x2", data, config)
    cp.train(m, data, cp.models.TrainConfig(epochs=1, batch_size=16), progress=False)
    s0 = torch.tensor([[0.5, 0.0], [-0.5, 0.0]]).repeat(50, 1)

    def one_step(model):
        g = torch.Generator().manual_seed(0)
        with torch.no_grad():
            return model.step(model.init_state(s0, g), torch.zeros(100, 1), g)[1]

    want = one_step(m)
    assert 0 < (want[:, 1] == 0).sum() < 100  # some stay put, some move
    loaded = cp.load_model(m.save(tmp_path / "e.pt"))
    assert loaded.members[0].info.still == (0, 1)
    torch.testing.assert_close(one_step(loaded), want, rtol=0, atol=0)


def _rewritten(model, tmp_path, edit) -> pathlib.Path:
    """``model``'s checkpoint with its header edited by ``edit(header)``."""
    from safetensors import safe_open
    from safetensors.torch import save_file

    with safe_open(str(model.save(tmp_path / "m.pt")), framework="pt") as f:
        header = json.loads(f.metadata()["competency"])
        header.pop("sha256")  # edited below: as if written before checkpoints had one
        tensors = {k: f.get_tensor(k) for k in f.keys()}  # noqa: SIM118
    edit(header)
    save_file(tensors, str(tmp_path / "old.pt"), metadata={"competency": json.dumps(header)})
    return tmp_path / "old.pt"


@pytest.mark.parametrize(
    "version,then,says",
    [
        ("0.2.0", {"split": "halves", "residual": False}, "split='halves', residual=False"),
        ("0.6.0", {"still": False}, "still=False"),
        ("0.7.1", {"encoder_reads": "all"}, "encoder_reads='all'"),
        ("0.7.1", {"encoder_reads": None}, "no encoder_reads"),  # 0.7 wrote none
        ("0.2.0", {"nll_beta": None}, "no nll_beta"),
    ],
)
def test_an_rvae_checkpoint_of_an_earlier_version_is_refused_in_one_line(
    data, tiny, tmp_path, version, then, says
):
    """0.2, 0.6 and 0.7 built other RVAEs (`RETIRED` says how): their checkpoints are
    refused in one line naming the file, the version and the settings, not rebuilt."""
    from competency.models.rvae import RETIRED

    def earlier(header):
        header["package_version"] = version
        header["config"].update(RETIRED)  # as 0.8 to 0.10 wrote today's model ...
        for k, v in then.items():  # ... but with the earlier model's settings
            header["config"].pop(k) if v is None else header["config"].update({k: v})

    path = _rewritten(cp.make_model("rvae", data, tiny.rvae, seed=0), tmp_path, earlier)
    with pytest.raises(cp.FileFormatError) as e:
        cp.load_model(path)
    text = str(e.value)
    assert "\n" not in text and text.startswith(f"{path} does not match a rvae model: ")
    assert f"an RVAE of competency {version} ({says})" in text and "retrain it" in text


def test_an_rvae_checkpoint_of_today_s_model_with_the_retired_settings_converts_once(
    data, tiny, tmp_path
):
    """0.8 to 0.10 wrote today's model with the retired settings at today's values: it loads
    as today's model (`rvae_config` drops them), weights and forecasts as they were."""
    from competency.models.rvae import RETIRED, rvae_config

    m = cp.make_model("rvae", data, tiny.rvae, seed=0)
    path = _rewritten(m, tmp_path, lambda h: h["config"].update(RETIRED))
    loaded = cp.load_model(path)
    assert loaded.config == m.config == rvae_config({**vars(m.config), **RETIRED}, "0.10.0")
    for name, value in m.state_dict().items():
        torch.testing.assert_close(loaded.state_dict()[name], value, rtol=0, atol=0)
    with pytest.raises(TypeError):  # the switches are gone from the config itself
        cp.models.RVAEConfig(still=False)


def test_unknown_kind_and_setting_are_named(data):
    with pytest.raises(cp.UnknownNameError, match="unknown model 'gan'.*mlp, rnn, rvae"):
        cp.make_model("gan", data)
    with pytest.raises(cp.InputError, match="no setting 'width'"):
        cp.make_model("rnn", data, width=3)


def test_nan_in_training_data_is_refused(data):
    obs = data.obs.copy()
    obs[0, 3, 1] = np.nan
    with pytest.raises(cp.InputError, match="NaN"):
        cp.make_model("rnn", cp.Trajectories(obs, data.actions, data.lengths, data.meta))


@pytest.mark.parametrize("kind", KINDS)
def test_step_without_a_generator_is_the_deterministic_mean(kind, trained):
    m = trained[kind]
    s0, a = torch.zeros(4, 4), torch.full((4, 1), 0.2)
    _, x = m.step(m.init_state(s0), a, None)
    _, y = m.step(m.init_state(s0), a, None)
    torch.testing.assert_close(x, y, rtol=0, atol=0)
    samples = torch.stack(
        [m.step(m.init_state(s0), a, torch.Generator().manual_seed(i))[1] for i in range(200)]
    )
    if m.stochastic:
        assert samples.std(0).max() > 0
        # the mean prediction lies within the spread of the samples
        assert ((x - samples.mean(0)).abs() <= 4 * samples.std(0) + 1e-6).all()
    else:
        torch.testing.assert_close(samples[0], x)


def test_resumed_training_equals_an_unbroken_run(data, tiny, tmp_path, monkeypatch):
    def fresh():
        return cp.make_model("rvae", data, tiny.model_config("rvae"), seed=0)

    config = replace(tiny.train, patience=10)
    unbroken = fresh()
    full = cp.train(unbroken, data, config, epochs=4, seed=0, progress=False)
    state = tmp_path / "state"
    train_killed_after(  # killed right after the second epoch's state
        monkeypatch,
        2,
        lambda: cp.train(fresh(), data, config, epochs=4, seed=0, progress=False, state_path=state),
    )
    resumed = fresh()
    again = cp.train(
        resumed, data, config, epochs=4, seed=0, progress=False, state_path=state, resume=True
    )
    assert [r["val"] for r in again.history] == [r["val"] for r in full.history]
    for a, b in zip(unbroken.parameters(), resumed.parameters(), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)


def test_resume_refuses_another_runs_state_and_a_torn_file(data, tiny, tmp_path):
    def run(**kwargs):
        model = cp.make_model("mlp", data, tiny.mlp)
        return cp.train(model, data, tiny.train, epochs=1, progress=False, **kwargs)

    state = tmp_path / "state"
    run(state_path=state)
    with pytest.raises(cp.InputError, match="another training run"):
        run(seed=5, state_path=state, resume=True)
    (tmp_path / "torn").write_bytes(state.read_bytes()[:100])
    with pytest.raises(cp.FileFormatError, match="not a competency training state"):
        run(state_path=tmp_path / "torn", resume=True)


def test_divergence_stops_with_the_epoch_and_term_and_keeps_the_last_good_state(
    data, tiny, tmp_path, monkeypatch
):
    model = cp.make_model("rvae", data, tiny.rvae, seed=0)
    real_loss, calls = model.loss, []

    def loss(batch, anneal=1.0, generator=None):
        value, metrics = real_loss(batch, anneal, generator)
        if model.training:
            calls.append(anneal)
            if anneal > 0.5:  # the second of two epochs blows up
                return value * float("nan"), {**metrics, "kl": float("nan")}
        return value, metrics

    monkeypatch.setattr(model, "loss", loss)
    state = tmp_path / "state"
    with pytest.raises(
        cp.DivergenceError, match=r"rvae training diverged at epoch 2: kl is not finite"
    ):
        cp.train(
            model,
            data,
            replace(tiny.train, patience=10),
            epochs=2,
            seed=0,
            progress=False,
            state_path=state,
        )
    saved = torch.load(state, weights_only=True)
    assert json.loads(saved["header"])["epoch"] == 1  # the last good epoch is on disk
    assert all(torch.isfinite(p).all() for p in model.parameters())


def forecast_hidden_factor(step, action: float, n_samples: int) -> dict[str, np.ndarray]:
    """Train the RVAE and the MLP on 400 synthetic 1-D episodes of 20 steps, each with a
    hidden factor (``step(x, a, rng) -> x_next``, one factor per episode row), and forecast
    each from 0 under a constant ``action``: ``{kind: [N, T] steps of each forecast}``."""
    rng = np.random.default_rng(0)
    E, T = 400, 20
    obs = np.zeros((E, T + 1, 1), np.float32)
    actions = rng.uniform(-1, 1, (E, T, 1)).astype(np.float32)
    factor = rng.random(E) < 0.5
    for t in range(T):
        obs[:, t + 1, 0] = step(obs[:, t, 0], actions[:, t, 0], factor, rng)
    meta = {"env_id": "synthetic", "action_low": [-1.0], "action_high": [1.0]}
    data = cp.Trajectories(obs, actions, np.full(E, T), meta)
    config = cp.models.TrainConfig(epochs=40, batch_size=32, patience=40)
    steps = {}
    for kind, sizes in (("rvae", {"hidden": 32, "layers": 2}), ("mlp", {"hidden": 32})):
        m = cp.make_model(kind, data, seed=0, **sizes)
        cp.train(m, data, config, seed=0, progress=False)
        fc = cp.forecast(
            m,
            cp.policies.from_callable(lambda o: np.full((len(o), 1), action)),
            np.zeros((1, 1)),
            horizon=T,
            n_samples=n_samples,
            seed=0,
        )
        steps[kind] = np.diff(fc.obs[0, :, :, 0], axis=1)
    return steps


def test_the_rvae_keeps_a_hidden_per_episode_noise_level_through_a_forecast():
    """Half the episodes are still, half are noisy, and nothing in the state says which: the
    RVAE's episode latent is drawn once per forecast, so its forecasts are still or noisy
    throughout (like the real episodes), while the Markovian MLP mixes both at every step."""
    steps = forecast_hidden_factor(
        lambda x, a, noisy, rng: x + np.where(noisy, 0.3, 0.0) * rng.standard_normal(len(x)),
        0.0,
        400,
    )
    spread = {kind: np.abs(s).mean(1) for kind, s in steps.items()}  # [N] per forecast
    still = (spread["rvae"] < 0.05).mean()
    assert 0.3 < still < 0.7  # about half the RVAE's forecasts are still episodes
    assert (spread["mlp"] < 0.05).mean() < 0.05  # the MLP's are all alike


def test_training_fits_the_rvae_episode_prior_and_a_checkpoint_keeps_it(trained, tmp_path):
    m = trained["rvae"]
    prior = m.episode_prior  # [M, 2, C] posterior means and log stds of training halves
    assert prior.abs().sum() > 0 and torch.isfinite(prior).all()
    assert len(torch.unique(prior[:, 0], dim=0)) > 1
    loaded = cp.load_model(m.save(tmp_path / "rvae.pt"))
    torch.testing.assert_close(loaded.episode_prior, prior, rtol=0, atol=0)
    s0 = torch.zeros(3, 4)
    a = loaded.init_state(s0, torch.Generator().manual_seed(0)).c
    b = m.init_state(s0, torch.Generator().manual_seed(0)).c
    torch.testing.assert_close(a, b, rtol=0, atol=0)
    assert not torch.equal(a[0], a[1])  # each forecast draws its own episode latent


def test_the_rvae_infers_a_hidden_per_episode_strength_from_the_residuals():
    """Each episode's actions move the state by a hidden strength (0.3 or 1): the episode
    latent tells the two apart, and the RVAE's forecasts under a constant action move at one
    of the two speeds, where the Markovian MLP's never move at the weak one."""
    steps = forecast_hidden_factor(
        lambda x, a, weak, rng: x + 0.1 * np.where(weak, 0.3, 1.0) * a, 1.0, 200
    )
    speed = {kind: s.mean(1) / 0.1 for kind, s in steps.items()}  # [N] per forecast
    weak, strong = np.abs(speed["rvae"] - 0.3) < 0.15, np.abs(speed["rvae"] - 1.0) < 0.15
    assert weak.mean() > 0.3 and strong.mean() > 0.3  # both strengths, each often
    assert (weak | strong).mean() > 0.9  # and little between them
    assert (np.abs(speed["mlp"] - 0.3) < 0.15).mean() < 0.05
