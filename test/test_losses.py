"""Imitation and LGC losses: known answers on hand-built vectors, pairing, and gradient routing."""
import math

import pytest
import torch

from monet_ros.model.config import ModelConfig
from monet_ros.model.losses import compute_losses, imitation_loss, lgc_loss, lgc_terms, LossConfig
from monet_ros.model.network import build_model, MoNetOutput

T = torch.tensor


def test_imitation_known_answer():
    """Per sample |d_steer| + lambda_tau |d_thr|, then the batch mean: (0.52 + 1.1) / 2."""
    pred = T([[0.5, 0.2], [-1.0, 1.0]])
    target = T([[0.0, 0.0], [0.0, 0.0]])
    assert imitation_loss(pred, target, 0.1).item() == pytest.approx(0.81)
    assert imitation_loss(pred, target, 0.0).item() == pytest.approx(0.75)
    assert imitation_loss(target, pred, 1.0).item() == pytest.approx((0.7 + 2.0) / 2)
    assert imitation_loss(pred, pred, 0.1).item() == 0.0


def test_imitation_rejects_bad_shapes():
    with pytest.raises(ValueError, match='same B'):
        imitation_loss(torch.zeros(2, 2), torch.zeros(3, 2), 0.1)
    with pytest.raises(ValueError, match=r'\(B, 2\)'):
        imitation_loss(torch.zeros(2, 3), torch.zeros(2, 3), 0.1)


def test_lgc_positive_branch():
    """Similar z (cos 1 >= kappa): the loss is 1 - cos(h_i, h_j)."""
    z = T([[1.0, 2.0], [2.0, 4.0]])
    assert lgc_loss(z, T([[1.0, 0.0], [0.0, 3.0]]), 0.5).item() == pytest.approx(1.0)
    assert lgc_loss(z, T([[1.0, 1.0], [2.0, 2.0]]), 0.5).item() == pytest.approx(0.0, abs=1e-6)
    assert lgc_loss(z, T([[1.0, 0.0], [-1.0, 0.0]]), 0.5).item() == pytest.approx(2.0)


def test_lgc_negative_branch_and_hinge():
    """Dissimilar z (cos 0 < kappa): max(0, cos h), so 0.6 stays and a negative cosine is 0."""
    z = T([[1.0, 0.0], [0.0, 1.0]])
    assert lgc_loss(z, T([[1.0, 0.0], [0.6, 0.8]]), 0.5).item() == pytest.approx(0.6)
    h = T([[1.0, 0.0], [-0.6, 0.8]], requires_grad=True)
    loss = lgc_loss(z, h, 0.5)
    assert loss.item() == 0.0
    loss.backward()
    assert torch.equal(h.grad, torch.zeros_like(h))


def test_lgc_threshold_is_inclusive():
    """cos(z_i, z_j) == kappa counts as similar (>=), here with orthogonal z and kappa = 0."""
    z = T([[1.0, 0.0], [0.0, 1.0]])
    h = T([[1.0, 0.0], [0.6, 0.8]])
    assert lgc_loss(z, h, 0.0).item() == pytest.approx(0.4)
    assert lgc_loss(z, h, 1e-6).item() == pytest.approx(0.6)


def test_neighbour_and_all_pairing_differ_known_answer():
    """B = 4, z alternating: neighbour pairs are all dissimilar; 'all' adds 2 similar pairs."""
    z = T([[1.0, 0.0], [0.0, 1.0], [1.0, 0.0], [0.0, 1.0]])
    h = T([[1.0, 2.0]] * 4)
    assert lgc_loss(z, h, 0.5, 'neighbour').item() == pytest.approx(1.0)
    assert lgc_loss(z, h, 0.5, 'all').item() == pytest.approx(8.0 / 12.0)


def test_neighbour_pairs_each_sample_with_the_previous_one():
    """Rolling by one pairs (0, 2), (1, 0), (2, 1): only (1, 0) is similar here."""
    z = T([[1.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    h = T([[1.0, 0.0], [0.0, 1.0], [0.6, 0.8]])
    # (0, 2): dissimilar, cos h = 0.6; (1, 0): similar, 1 - 0 = 1; (2, 1): dissimilar, 0.8.
    assert lgc_loss(z, h, 0.5, 'neighbour').item() == pytest.approx((0.6 + 1.0 + 0.8) / 3)


def reference_lgc(z, h, kappa, pairs):
    total = 0.0
    for i, j in pairs:
        cz = float(torch.dot(z[i], z[j]) / (z[i].norm() * z[j].norm()))
        ch = float(torch.dot(h[i], h[j]) / (h[i].norm() * h[j].norm()))
        total += 1.0 - ch if cz >= kappa else max(0.0, ch)
    return total / len(pairs)


def test_lgc_matches_loop_reference_on_random_vectors():
    """Both pairings agree with a plain double loop over Eq. 7 on random data."""
    gen = torch.Generator().manual_seed(3)
    # A shared offset makes some z pairs similar and some not, so both branches occur.
    z = torch.randn(7, 5, generator=gen) + T([1.0, 0.0, 0.0, 0.0, 0.0])
    h = torch.randn(7, 3, generator=gen)
    b = z.shape[0]
    all_pairs = [(i, j) for i in range(b) for j in range(b) if i != j]
    neighbour = [(i, (i - 1) % b) for i in range(b)]
    assert lgc_loss(z, h, 0.5, 'all').item() == pytest.approx(
        reference_lgc(z, h, 0.5, all_pairs), abs=1e-6)
    assert lgc_loss(z, h, 0.5, 'neighbour').item() == pytest.approx(
        reference_lgc(z, h, 0.5, neighbour), abs=1e-6)


def test_lgc_branch_choice_carries_no_gradient_to_z():
    """The z_p comparison is detached: LGC's gradient reaches only h."""
    z = torch.randn(4, 6, requires_grad=True)
    h = torch.randn(4, 3, requires_grad=True)
    grad_z, grad_h = torch.autograd.grad(lgc_loss(z, h, -1.0, 'all'), [z, h], allow_unused=True)
    assert grad_z is None
    assert grad_h.abs().sum() > 0


def test_lgc_edge_cases():
    """Batch of one: zero, still differentiable. Zero vectors read as orthogonal. Bad pairing."""
    h = torch.randn(1, 3, requires_grad=True)
    loss = lgc_loss(torch.randn(1, 4), h, 0.5)
    assert loss.item() == 0.0
    loss.backward()
    assert torch.equal(h.grad, torch.zeros_like(h))
    z = T([[0.0, 0.0], [1.0, 0.0]])
    assert lgc_loss(z, T([[1.0, 0.0], [0.6, 0.8]]), 0.5).item() == pytest.approx(0.6)
    assert math.isfinite(lgc_loss(z, torch.zeros(2, 2), 0.5).item())
    with pytest.raises(ValueError, match='pairing'):
        lgc_loss(z, z, 0.5, 'random')
    with pytest.raises(ValueError, match='same B'):
        lgc_loss(torch.zeros(3, 2), torch.zeros(2, 2), 0.5)


def test_loss_config_validation():
    cfg = LossConfig()
    assert (cfg.lambda_tau, cfg.lambda_lgc, cfg.kappa, cfg.pairing) == (0.1, 5e-4, 0.5,
                                                                        'neighbour')
    with pytest.raises(ValueError, match='pairing'):
        LossConfig(pairing='random')
    with pytest.raises(ValueError, match='kappa'):
        LossConfig(kappa=2.0)
    with pytest.raises(ValueError, match='>= 0'):
        LossConfig(lambda_lgc=-1.0)


def hand_output(latent_decision):
    z_p = T([[1.0, 0.0], [0.0, 1.0]])
    return MoNetOutput(action=T([[0.5, 0.2], [-1.0, 1.0]]), latent_decision=latent_decision,
                       z_p=z_p, z_c=torch.zeros(2, 2), attention=torch.ones(2, 1, 1))


def test_compute_losses_weights_and_variants():
    """total = imitation + lambda_LGC * lgc; lgc is exactly 0 for vitnet and monet_nolgc."""
    target = torch.zeros(2, 2)
    cfg = LossConfig(lambda_lgc=0.5)
    monet = compute_losses(hand_output(T([[1.0, 0.0], [0.6, 0.8]])), target, cfg, 'monet')
    assert monet['imitation'].item() == pytest.approx(0.81)
    assert monet['lgc'].item() == pytest.approx(0.6)
    assert monet['total'].item() == pytest.approx(0.81 + 0.5 * 0.6)
    for variant, latent in (('monet_nolgc', T([[1.0, 0.0], [0.6, 0.8]])), ('vitnet', None)):
        losses = compute_losses(hand_output(latent), target, cfg, variant)
        assert losses['lgc'].item() == 0.0 and losses['lgc'].dim() == 0
        assert losses['total'].item() == pytest.approx(0.81)
    with pytest.raises(ValueError, match='latent decision'):
        compute_losses(hand_output(None), target, cfg, 'monet')
    with pytest.raises(ValueError, match='variant'):
        compute_losses(hand_output(None), target, cfg, 'monet_xl')


TINY = dict(image_size=96, cnn_channels=8, map_feature_dim=8, planning_token_dim=8,
            attn_dim=8, latent_dim=4, control_pre_hidden=(16,))


@pytest.mark.slow
@pytest.mark.parametrize('variant', ['monet', 'monet_mul', 'monet_iden'])
def test_lgc_gradient_reaches_perception_and_planning_never_control(variant):
    """Backpropagating L_LGC alone: perception (and planning) get gradient, control exactly 0."""
    torch.manual_seed(0)
    model = build_model(ModelConfig(variant=variant, **TINY)).eval()
    gen = torch.Generator().manual_seed(1)
    image = torch.rand(4, 1, 96, 96, generator=gen) * 2 - 1
    topology_map = torch.rand(4, 3, 64, 64, generator=gen)
    out = model(image, topology_map)
    # kappa = -1 makes every pair "similar", so the loss is 1 - cos(h_i, h_j) and not flat.
    loss = lgc_loss(out.z_p, out.latent_decision, -1.0, 'all')
    assert loss.item() > 0
    model.zero_grad(set_to_none=True)
    loss.backward()
    groups = model.module_parameters()

    def grad_norm(group):
        return sum(0.0 if p.grad is None else p.grad.abs().sum().item() for _, p in group)

    assert grad_norm(groups['control']) == 0.0
    assert all(p.grad is None or not p.grad.any() for _, p in groups['control'])
    assert grad_norm([g for g in groups['perception'] if 'image_cnn' in g[0]]) > 0
    assert grad_norm([g for g in groups['perception'] if 'map_fc' in g[0]]) > 0
    if variant != 'monet_iden':
        assert grad_norm(groups['planning']) > 0
    # The imitation loss, by contrast, does reach control.
    model.zero_grad(set_to_none=True)
    imitation_loss(model(image, topology_map).action, torch.zeros(4, 2), 0.1).backward()
    assert grad_norm(groups['control']) > 0


def test_centred_pairs_see_past_a_shared_direction():
    """Raw z_p sharing one big mean direction makes every pair positive; centred it does not."""
    offset = torch.full((1, 8), 10.0)
    task = torch.tensor([[1.0, 0, 0, 0, 0, 0, 0, 0], [-1.0, 0, 0, 0, 0, 0, 0, 0]] * 2)
    z = offset + task  # (4, 8): tasks alternate, neighbours are of different tasks
    h = torch.randn(4, 3, requires_grad=True)
    _, raw = lgc_terms(z, h, 0.5, 'neighbour', 'raw')
    _, centred = lgc_terms(z, h, 0.5, 'neighbour', 'centred')
    _, standardised = lgc_terms(z, h, 0.5, 'all', 'standardised')
    assert raw.item() == 1.0 and centred.item() == 0.0
    # All ordered pairs of 4 samples, 2 per task: 4 of the 12 pairs are same-task.
    assert standardised.item() == pytest.approx(4 / 12)
    # The choice never carries a gradient into z_p, whatever space it is made in.
    zg = z.clone().requires_grad_(True)
    loss, _ = lgc_terms(zg, h, 0.5, 'all', 'standardised')
    loss.backward()
    assert zg.grad is None and h.grad is not None


def test_pair_features_config_and_reported_fraction():
    """LossConfig checks pair_features; compute_losses reports the positive fraction."""
    with pytest.raises(ValueError, match='pair_features'):
        LossConfig(pair_features='whitened')
    cfg = LossConfig(pair_features='centred', lambda_lgc=1.0)
    out = MoNetOutput(action=torch.zeros(4, 2), latent_decision=torch.randn(4, 3),
                      z_p=torch.randn(4, 5), z_c=None, attention=None)
    losses = compute_losses(out, torch.zeros(4, 2), cfg, 'monet')
    assert 0.0 <= losses['lgc_positive_fraction'].item() <= 1.0
    assert 'lgc_positive_fraction' not in compute_losses(out, torch.zeros(4, 2), cfg, 'vitnet')
