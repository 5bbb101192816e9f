"""MoNet's training losses: weighted L1 imitation (Eq. 6) and latent-guided contrastive (Eq. 7-8).

Pure functions of tensors plus one typed config; the trainer sums them with compute_losses().
"""
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from monet_ros.model.config import VARIANTS

PAIRINGS = ('neighbour', 'all')
# What the positive/negative choice of LGC looks at. 'raw': z_p as it is (the paper). Raw z_p
# shares one large mean direction, so most pairs, of different tasks too, pass cos >= kappa and
# LGC only pulls h_d together; 'centred' subtracts the batch mean of z_p first, 'standardised'
# also divides each feature by its batch standard deviation. Both depart from the paper (and
# the authors' code) to make the pairs say something about the task; see docs/model.md.
PAIR_FEATURES = ('raw', 'centred', 'standardised')
# Variants whose training objective has no LGC term: ViTNet has no latent decision, and
# MoNet-NoLGC is MoNet trained with lambda_LGC = 0 (paper section 4.2).
NO_LGC_VARIANTS = ('vitnet', 'monet_nolgc')
# Guards the cosine against zero vectors (cos with a zero vector reads as 0, orthogonal).
COS_EPS = 1e-8


@dataclass
class LossConfig:
    """Loss weights and the LGC pairing; defaults are the authors' (paper appendix table)."""

    lambda_tau: float = 0.1
    lambda_lgc: float = 5e-4
    kappa: float = 0.5
    # 'neighbour': sample i against sample i - 1 of the batch (the authors' roll by one);
    # 'all': every ordered pair i != j, a permitted generalisation with B(B-1) pairs.
    pairing: str = 'neighbour'
    # Which z_p the pair choice looks at: 'raw' (paper), 'centred' or 'standardised' over the
    # batch (PAIR_FEATURES).
    pair_features: str = 'raw'

    def __post_init__(self):
        if self.pairing not in PAIRINGS:
            raise ValueError(f'loss.pairing {self.pairing!r} is not one of {PAIRINGS}')
        if self.pair_features not in PAIR_FEATURES:
            raise ValueError(f'loss.pair_features {self.pair_features!r} is not one of '
                             f'{PAIR_FEATURES}')
        if self.lambda_tau < 0 or self.lambda_lgc < 0:
            raise ValueError('loss.lambda_tau and loss.lambda_lgc must be >= 0')
        if not -1.0 <= self.kappa <= 1.0:
            raise ValueError(f'loss.kappa is a cosine threshold in [-1, 1], got {self.kappa!r}')


def _check_pair(name_a, a, name_b, b):
    if a.dim() != 2 or b.dim() != 2 or a.shape[0] != b.shape[0]:
        raise ValueError(f'{name_a} and {name_b} must be (B, D) tensors with the same B, got '
                         f'{tuple(a.shape)} and {tuple(b.shape)}')


def imitation_loss(pred_action, target_action, lambda_tau):
    """Return the batch mean of |steer_c - steer| + lambda_tau * |thr_c - thr| (Eq. 6).

    Both actions are (B, 2) = [steering, throttle].
    """
    _check_pair('pred_action', pred_action, 'target_action', target_action)
    if pred_action.shape[1] != 2 or target_action.shape[1] != 2:
        raise ValueError(f'actions must be (B, 2) [steering, throttle], got '
                         f'{tuple(pred_action.shape)} and {tuple(target_action.shape)}')
    error = (pred_action - target_action).abs()  # (B, 2)
    return (error[:, 0] + lambda_tau * error[:, 1]).mean()


def _cosine_matrix(x):
    unit = x / x.norm(dim=1, keepdim=True).clamp_min(COS_EPS)
    return unit @ unit.t()  # (B, D) @ (D, B) -> (B, B)


def pair_space(z_p, pair_features='raw'):
    """Return z_p (detached) as the pair choice sees it: raw, batch-centred or standardised."""
    if pair_features not in PAIR_FEATURES:
        raise ValueError(f'pair_features {pair_features!r} is not one of {PAIR_FEATURES}')
    z = z_p.detach()
    if pair_features == 'raw':
        return z
    z = z - z.mean(dim=0, keepdim=True)
    if pair_features == 'standardised':
        z = z / z.std(dim=0, unbiased=False, keepdim=True).clamp_min(COS_EPS)
    return z


def lgc_terms(z_p, latent_decision, kappa, pairing='neighbour', pair_features='raw'):
    """Return (loss, positive fraction) of the latent-guided contrastive loss (Eq. 7).

    A pair (i, j) is positive when cos(z_i, z_j) >= kappa and costs 1 - cos(h_i, h_j); else it
    costs max(0, cos(h_i, h_j)); the loss is the mean over the chosen pairs and the fraction is
    the share of them that are positive (a detached scalar). The choice uses z_p detached (and
    seen through ``pair_features``): LGC's gradient reaches the network only through h_d. z_p is
    (B, D_p), latent_decision (B, N_d). A batch of one has no pair and gives a zero loss that
    keeps the graph (so a last short batch does not break training) and a NaN fraction.
    """
    _check_pair('z_p', z_p, 'latent_decision', latent_decision)
    if pairing not in PAIRINGS:
        raise ValueError(f'pairing {pairing!r} is not one of {PAIRINGS}')
    batch = z_p.shape[0]
    if batch < 2:
        return latent_decision.sum() * 0.0, torch.tensor(float('nan'))
    z = pair_space(z_p, pair_features)
    if pairing == 'neighbour':
        # Pair i with i - 1 (batch rolled by one), as the authors do: B pairs.
        cos_z = F.cosine_similarity(z, torch.roll(z, 1, dims=0), dim=1, eps=COS_EPS)
        cos_h = F.cosine_similarity(latent_decision, torch.roll(latent_decision, 1, dims=0),
                                    dim=1, eps=COS_EPS)
    else:
        off_diagonal = ~torch.eye(batch, dtype=torch.bool, device=z_p.device)
        cos_z = _cosine_matrix(z)[off_diagonal]  # (B, B) -> (B * (B - 1),)
        cos_h = _cosine_matrix(latent_decision)[off_diagonal]
    positive = cos_z >= kappa
    per_pair = torch.where(positive, 1.0 - cos_h, cos_h.clamp_min(0.0))
    return per_pair.mean(), positive.float().mean().detach()


def lgc_loss(z_p, latent_decision, kappa, pairing='neighbour', pair_features='raw'):
    """Return the latent-guided contrastive loss (Eq. 7); see lgc_terms."""
    return lgc_terms(z_p, latent_decision, kappa, pairing, pair_features)[0]


def compute_losses(output, target_action, loss_cfg, variant):
    """Return {'total', 'imitation', 'lgc', ...} for a MoNetOutput (Eq. 8: L_pi + lambda * L_LGC).

    'lgc' is a zero tensor for vitnet and monet_nolgc, which have no LGC term; with one,
    'lgc_positive_fraction' is the detached share of LGC pairs that were positive.
    """
    if variant not in VARIANTS:
        raise ValueError(f'variant {variant!r} is not one of {VARIANTS}')
    imitation = imitation_loss(output.action, target_action, loss_cfg.lambda_tau)
    if variant in NO_LGC_VARIANTS:
        lgc = torch.zeros((), dtype=imitation.dtype, device=imitation.device)
    else:
        if output.latent_decision is None:
            raise ValueError(f'variant {variant!r} needs a latent decision, the output has none')
        lgc, positive = lgc_terms(output.z_p, output.latent_decision, loss_cfg.kappa,
                                  loss_cfg.pairing, loss_cfg.pair_features)
        return {'total': imitation + loss_cfg.lambda_lgc * lgc, 'imitation': imitation,
                'lgc': lgc, 'lgc_positive_fraction': positive}
    return {'total': imitation + loss_cfg.lambda_lgc * lgc, 'imitation': imitation, 'lgc': lgc}
