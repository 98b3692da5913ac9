"""The convolutional family's samplers: per-step, time-correlated, latent and world (joint) (models/conv.py)."""
import math

import torch

from pedcast_train import models
from pedcast_train.contract import PRED_LEN, draw_noise, example_inputs, metadata
from pedcast_train.geometry import Gaussian2d, future_displacements, masked_nll
from pedcast_train.models.conv import ConvPredictor


def test_time_correlation_starts_as_identity_and_keeps_unit_rows():
    torch.manual_seed(0)
    model = models.build("si-pvi-conv-vel-corr")
    assert torch.allclose(model.time_correlation(), torch.eye(PRED_LEN))
    with torch.no_grad():
        model.time_mix.normal_()
        model.time_log_diag.normal_()
    c = model.time_correlation()
    assert torch.allclose(c.norm(dim=1), torch.ones(PRED_LEN), atol=1e-6)
    assert torch.equal(c, torch.tril(c)) and (torch.diagonal(c) > 0).all()


def test_identity_correlation_equals_the_per_step_model():
    torch.manual_seed(0)
    corr = models.build("si-pvi-conv-vel-corr")
    step = models.build("si-pvi-conv-vel")
    missing = step.load_state_dict(corr.state_dict(), strict=False)
    assert set(missing.unexpected_keys) == {"time_mix", "time_log_diag"} and not missing.missing_keys
    inputs = example_inputs(2, 3, 2, 5, seed=4)
    with torch.no_grad():
        assert torch.allclose(corr(*inputs), step(*inputs))
    ped_obs, ped_mask, veh_obs, veh_mask, _ = inputs
    fut = ped_obs[:, :, -1:] + torch.randn(2, 3, PRED_LEN, 2).cumsum(2) * 0.3
    target = future_displacements(ped_obs, fut)
    g = Gaussian2d(corr.backbone(ped_obs, ped_mask, veh_obs, veh_mask))
    assert torch.allclose(corr.correlated_nll(g, target, ped_mask), masked_nll(g, target, ped_mask), atol=1e-5)


def test_correlated_nll_is_the_joint_gaussian_of_the_samples():
    """12 x (NLL per step) = -log N(d; mu, Sigma) - 12 log(2 pi), where Sigma is the covariance of the sampler's
    displacements: d = mu + blockdiag(L_t) (C kron I2) u, u ~ N(0, I)."""
    torch.manual_seed(1)
    model = models.build("si-pvi-conv-vel-corr").double()
    with torch.no_grad():
        model.time_mix.normal_(0, 0.5)
        model.time_log_diag.normal_(0, 0.3)
    raw = torch.randn(1, 1, PRED_LEN, 5, dtype=torch.float64) * 0.5
    g = Gaussian2d(raw)
    target = torch.randn(1, 1, PRED_LEN, 2, dtype=torch.float64) * 0.3
    ours = model.correlated_nll(g, target, torch.ones(1, 1, dtype=torch.float64)) * PRED_LEN
    sx, sy, rho = g.sigma[0, 0, :, 0], g.sigma[0, 0, :, 1], g.rho[0, 0]
    lt = torch.zeros(2 * PRED_LEN, 2 * PRED_LEN, dtype=torch.float64)
    for t in range(PRED_LEN):
        lt[2 * t, 2 * t] = sx[t]
        lt[2 * t + 1, 2 * t] = sy[t] * rho[t]
        lt[2 * t + 1, 2 * t + 1] = sy[t] * torch.sqrt(1 - rho[t] ** 2)
    a = lt @ torch.kron(model.time_correlation().detach(), torch.eye(2, dtype=torch.float64))
    mvn = torch.distributions.MultivariateNormal(g.mu[0, 0].reshape(-1), covariance_matrix=a @ a.T)
    expected = -mvn.log_prob(target[0, 0].reshape(-1)) - PRED_LEN * math.log(2 * math.pi)
    assert torch.allclose(ours.detach(), expected, atol=1e-8)


def test_latent_sampler_uses_its_own_noise_size_and_the_variety_loss_trains():
    torch.manual_seed(2)
    model = models.build("si-pvi-conv-vel-latent")
    assert model.noise_dim == 16
    ped_obs, ped_mask, veh_obs, veh_mask, noise = example_inputs(2, 3, 2, 4, k=model.noise_dim, seed=5)
    pred = model(ped_obs, ped_mask, veh_obs, veh_mask, noise)
    assert pred.shape == (2, 4, 3, PRED_LEN, 2)
    assert (pred[:, 0] - pred[:, 1]).abs().max() > 1e-4  # samples differ
    fut = ped_obs[:, :, -1:] + (ped_obs[:, :, -1:] - ped_obs[:, :, -2:-1]) * torch.arange(1, 13.0)[:, None]
    loss = model.loss(ped_obs, ped_mask, veh_obs, veh_mask, fut)
    loss.backward()
    assert loss.item() > 0 and model.decoder[0].weight.grad.abs().sum() > 0


def test_draw_noise_shares_the_scene_components_and_keeps_v1_draws():
    g = lambda: torch.Generator().manual_seed(3)  # noqa: E731
    assert torch.equal(draw_noise(2, 4, 3, 16, 0, g()), torch.randn(2, 4, 3, 16, generator=g()))
    z = draw_noise(2, 4, 3, 16, 6, g())
    assert torch.equal(z[..., 10:], z[:, :, :1, 10:].expand(2, 4, 3, 6))  # one world per (scene, sample)
    assert not torch.equal(z[:, :, 0, :10], z[:, :, 1, :10])  # and each pedestrian its own rest
    assert not torch.equal(z[:, 0, 0, 10:], z[:, 1, 0, 10:])


def test_world_sampler_is_contract_v1_1_and_its_losses_see_the_scene():
    torch.manual_seed(4)
    model = models.build("si-pvi-conv-vel-joint")
    assert (model.noise_dim, model.scene_noise_dim, model.joint) == (16, 16, True)
    meta = metadata(model, "dut-fit")
    assert (meta["pedcast.contract"], meta["pedcast.scene_noise_dim"], meta["pedcast.joint"]) == ("1.1", "16", "true")
    assert "pedcast.joint" not in metadata(models.build("si-pvi-conv-vel-latent"), "dut-fit")
    ped_obs, ped_mask, veh_obs, veh_mask, _ = example_inputs(2, 3, 2, 4, k=16, seed=5)
    fut = ped_obs[:, :, -1:] + (ped_obs[:, :, -1:] - ped_obs[:, :, -2:-1]) * torch.arange(1, 13.0)[:, None]
    loss = model.loss(ped_obs, ped_mask, veh_obs, veh_mask, fut)
    loss.backward()
    assert loss.item() > 0 and model.decoder[0].weight.grad.abs().sum() > 0
    # the overlap hinge: two pedestrians 0.1 m apart for all 12 steps in one world, counted for each of the pair
    last = torch.tensor([[[0.0, 0.0], [0.1, 0.0], [5.0, 0.0]]])
    pos = torch.zeros(1, 1, 3, PRED_LEN, 2)
    got = ConvPredictor.overlap(last, pos, torch.ones(1, 3))
    assert abs(got.item() - 2 * PRED_LEN * (0.3 - 0.1)) < 1e-3
    assert ConvPredictor.overlap(last, pos, torch.tensor([[1.0, 0.0, 1.0]])).item() == 0.0
