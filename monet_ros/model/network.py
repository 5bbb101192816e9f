"""The MoNet network family: perception (CNN + ViT block), planning (latent decision), control.

One class, :class:`MoNet`, built by :func:`build_model` from a :class:`ModelConfig`; the variant
switch of paper section 4.2 selects how (and whether) the latent decision modulates control.
"""
import math
import typing

import torch
from torch import nn

from monet_ros.model.config import CNN_LAYERS, ModelConfig


class MoNetOutput(typing.NamedTuple):
    """What one forward pass exposes (B = batch, T = perception tokens, N_d = latent width).

    ``action`` (B, 2) in (-1, 1) = [steering, throttle]; ``latent_decision`` (B, N_d), or None
    for vitnet (for monet_iden it is z_p, (B, fusion_dim)); ``z_p`` (B, fusion_dim) fusion vector;
    ``z_c`` = FC(x_pre) before top-down modulation, (B, N_d) (fusion_dim for monet_iden);
    ``attention`` (B, T, T) perception attention, rows are queries and each row sums to 1.
    """

    action: torch.Tensor
    latent_decision: typing.Optional[torch.Tensor]
    z_p: torch.Tensor
    z_c: torch.Tensor
    attention: torch.Tensor


def conv_trunk(*, in_channels, channels):
    """Return the three conv blocks shared by image and map (layout pinned in CNN_LAYERS)."""
    (k1, s1, p1), (kp1, sp1, pp1), (k2, s2, p2), (kp2, sp2, pp2), (k3, s3, p3), (kp3, sp3, pp3) = (
        CNN_LAYERS)
    # bias=False: every conv is followed by BatchNorm, whose shift makes a conv bias redundant.
    return nn.Sequential(
        nn.Conv2d(in_channels, channels, k1, stride=s1, padding=p1, bias=False),
        nn.BatchNorm2d(channels),
        nn.ReLU(),
        nn.MaxPool2d(kp1, stride=sp1, padding=pp1),
        nn.Conv2d(channels, channels, k2, stride=s2, padding=p2, bias=False),
        nn.BatchNorm2d(channels),
        nn.ReLU(),
        nn.MaxPool2d(kp2, stride=sp2, padding=pp2),
        nn.Conv2d(channels, channels, k3, stride=s3, padding=p3, bias=False),
        nn.BatchNorm2d(channels),
        nn.ReLU(),
        nn.MaxPool2d(kp3, stride=sp3, padding=pp3),
    )


class SelfAttention(nn.Module):
    """Single-head scaled dot-product self-attention that returns its attention matrix.

    Written out (matmul + softmax) instead of nn.MultiheadAttention so that A is an ordinary
    output of the traced graph and exports to ONNX as one.
    """

    def __init__(self, *, width, attn_dim):
        super().__init__()
        self.query = nn.Linear(width, attn_dim)
        self.key = nn.Linear(width, attn_dim)
        self.value = nn.Linear(width, attn_dim)
        self.proj = nn.Linear(attn_dim, width)
        self.scale = 1.0 / math.sqrt(attn_dim)

    def forward(self, tokens):
        """Map (B, N, width) tokens to ((B, N, width) mixed tokens, (B, N, N) attention)."""
        q = self.query(tokens)  # (B, N, D) -> (B, N, d_k)
        k = self.key(tokens)
        v = self.value(tokens)
        scores = torch.matmul(q, k.transpose(1, 2)) * self.scale  # (B, N, d_k) @ (B, d_k, N)
        attention = torch.softmax(scores, dim=-1)  # (B, N, N), row i = query i
        mixed = torch.matmul(attention, v)  # (B, N, N) @ (B, N, d_k) -> (B, N, d_k)
        return self.proj(mixed), attention


class EncoderBlock(nn.Module):
    """One pre-LayerNorm Transformer encoder block (paper appendix Eq. 13-14), ReLU MLP.

    z' = Drop(MSA(LN(z))) + z;  z_out = Drop(MLP(LN(z'))) + z'. Dropout acts on the branch
    outputs only, never on A, so the exposed attention rows always sum to 1.
    """

    def __init__(self, *, width, attn_dim, mlp_ratio, dropout):
        super().__init__()
        hidden = max(1, int(round(width * mlp_ratio)))
        self.norm_attn = nn.LayerNorm(width)
        self.attn = SelfAttention(width=width, attn_dim=attn_dim)
        self.drop_attn = nn.Dropout(dropout)
        self.norm_mlp = nn.LayerNorm(width)
        self.mlp = nn.Sequential(nn.Linear(width, hidden), nn.ReLU(), nn.Linear(hidden, width))
        self.drop_mlp = nn.Dropout(dropout)

    def forward(self, tokens):
        """Map (B, N, width) tokens to ((B, N, width), (B, N, N) attention)."""
        mixed, attention = self.attn(self.norm_attn(tokens))
        tokens = tokens + self.drop_attn(mixed)
        tokens = tokens + self.drop_mlp(self.mlp(self.norm_mlp(tokens)))
        return tokens, attention


class MatrixNormBlock(nn.Module):
    """The authors' planning block: LayerNorm over the whole token matrix, not per token.

    z = LN_NW(z_in); z' = Drop(MSA(z)) + z; z'' = LN_NW(z'); z_out = Drop(MLP(z'')) + z'',
    where LN_NW normalises all N x W values of a sample together (with N x W affine weights).
    """

    def __init__(self, *, tokens, width, attn_dim, mlp_ratio, dropout):
        super().__init__()
        hidden = max(1, int(round(width * mlp_ratio)))
        self.norm_in = nn.LayerNorm((tokens, width))
        self.attn = SelfAttention(width=width, attn_dim=attn_dim)
        self.drop_attn = nn.Dropout(dropout)
        self.norm_post = nn.LayerNorm((tokens, width))
        self.mlp = nn.Sequential(nn.Linear(width, hidden), nn.ReLU(), nn.Linear(hidden, width))
        self.drop_mlp = nn.Dropout(dropout)

    def forward(self, tokens):
        """Map (B, N, width) tokens to ((B, N, width), (B, N, N) attention)."""
        tokens = self.norm_in(tokens)
        mixed, attention = self.attn(tokens)
        tokens = self.norm_post(tokens + self.drop_attn(mixed))
        tokens = tokens + self.drop_mlp(self.mlp(tokens))
        return tokens, attention


class Perception(nn.Module):
    """Module P: image CNN + ViT block -> z_att; map CNN -> z_M; z_p = [z_att, z_M] (Eq. 1)."""

    def __init__(self, *, cfg):
        super().__init__()
        self.image_cnn = conv_trunk(in_channels=cfg.image_channels, channels=cfg.cnn_channels)
        # One learned positional value per token per positional channel, concatenated (paper
        # Eq. 12), not added; std-1 init like the authors' so it is on the features' scale.
        self.image_pos = nn.Parameter(torch.randn(1, cfg.num_tokens, cfg.pos_channels))
        self.encoder = EncoderBlock(width=cfg.token_dim, attn_dim=cfg.attn_dim,
                                    mlp_ratio=cfg.mlp_ratio, dropout=cfg.attn_dropout)
        self.map_cnn = conv_trunk(in_channels=cfg.map_channels, channels=cfg.cnn_channels)
        self.map_fc = nn.Linear(cfg.cnn_channels * cfg.map_grid ** 2, cfg.map_feature_dim)

    def forward(self, image, topology_map):
        """Return (z_p (B, fusion_dim), attention (B, T, T))."""
        features = self.image_cnn(image)  # (B, 1, 224, 224) -> (B, 64, 6, 6)
        tokens = features.flatten(2).transpose(1, 2)  # (B, 64, 6, 6) -> (B, 36, 64)
        pos = self.image_pos.expand(tokens.shape[0], -1, -1)  # (1, 36, 1) -> (B, 36, 1)
        tokens = torch.cat([tokens, pos], dim=2)  # (B, 36, 64) -> (B, 36, 65)
        tokens, attention = self.encoder(tokens)
        z_att = tokens.mean(dim=1)  # (B, 36, 65) -> (B, 65)
        map_features = self.map_cnn(topology_map).flatten(1)  # (B, 64, 1, 1) -> (B, 64)
        z_map = self.map_fc(map_features)  # (B, 64) -> (B, 64)
        # No nonlinearity after the fusion (paper section 3.2).
        return torch.cat([z_att, z_map], dim=1), attention  # (B, 65 + 64) = (B, 129)


class Planning(nn.Module):
    """Module Q: tokenise every scalar of z_p, one encoder block, linear read-out to h_d (Eq. 1).

    Read-out choice (``cfg.planning_readout``): the paper says only "a linear layer to the
    output of the Transformer encoder". The default, 'mean', mean-pools the 129 output tokens and
    applies Linear(65 -> N_d): this is what the authors' release does, it mirrors the perception
    module's mean-pool, and it keeps h_d's read-out small (1k weights). 'flatten' reads all
    tokens, Linear(129 * 65 -> N_d) (134k weights), for when token order should matter more.
    No activation on h_d (paper); an optional softmax with temperature (authors' release).
    ``cfg.planning_norm`` 'matrix' swaps the pre-LN block for the authors' MatrixNormBlock.
    """

    def __init__(self, *, cfg):
        super().__init__()
        width = cfg.planning_token_dim + cfg.pos_channels
        self.embed = nn.Linear(1, cfg.planning_token_dim)
        self.pos = nn.Parameter(torch.randn(1, cfg.fusion_dim, cfg.pos_channels))
        if cfg.planning_norm == 'matrix':
            self.encoder = MatrixNormBlock(tokens=cfg.fusion_dim, width=width,
                                           attn_dim=cfg.attn_dim, mlp_ratio=cfg.mlp_ratio,
                                           dropout=cfg.attn_dropout)
        else:
            self.encoder = EncoderBlock(width=width, attn_dim=cfg.attn_dim,
                                        mlp_ratio=cfg.mlp_ratio, dropout=cfg.attn_dropout)
        self.flatten_readout = cfg.planning_readout == 'flatten'
        readout_in = width * cfg.fusion_dim if self.flatten_readout else width
        self.readout = nn.Linear(readout_in, cfg.latent_dim)
        self.latent_softmax = cfg.latent_softmax
        self.temperature = cfg.latent_temperature

    def forward(self, z_p):
        """Map z_p (B, fusion_dim) to the latent decision h_d (B, N_d)."""
        tokens = self.embed(z_p.unsqueeze(2))  # (B, 129) -> (B, 129, 1) -> (B, 129, 64)
        pos = self.pos.expand(tokens.shape[0], -1, -1)  # (1, 129, 1) -> (B, 129, 1)
        tokens = torch.cat([tokens, pos], dim=2)  # (B, 129, 64) -> (B, 129, 65)
        tokens, _ = self.encoder(tokens)
        if self.flatten_readout:
            pooled = tokens.flatten(1)  # (B, 129, 65) -> (B, 8385)
        else:
            pooled = tokens.mean(dim=1)  # (B, 129, 65) -> (B, 65)
        latent_decision = self.readout(pooled)  # -> (B, N_d)
        if self.latent_softmax:
            latent_decision = torch.softmax(latent_decision / self.temperature, dim=1)
        return latent_decision


def mlp(sizes):
    """Linear layers through ``sizes`` with ReLU between them (none after the last)."""
    layers = []
    for i, (n_in, n_out) in enumerate(zip(sizes[:-1], sizes[1:])):
        if i > 0:
            layers.append(nn.ReLU())
        layers.append(nn.Linear(n_in, n_out))
    return nn.Sequential(*layers)


class Control(nn.Module):
    """Module R: x_pre = MLP_pre(z_p); x_mod = FC(x_pre) (+ or *) h_d; a = tanh(MLP_post(x_mod)).

    MLP_pre is Linear(129 -> 256) ReLU Linear(256 -> 256) ReLU Linear(256 -> N_d), with no
    activation on x_pre (the paper's Eq. 3 has none). MLP_post is ReLU -> Linear(N_d -> 2)
    by default; ``control_post_hidden`` inserts hidden layers (ReLU between). For monet_iden the
    width N_d is replaced by fusion_dim so that FC(x_pre) + z_p is defined.
    """

    def __init__(self, *, cfg):
        super().__init__()
        width = cfg.decision_dim
        self.mode = {'vitnet': 'none', 'monet_mul': 'mul'}.get(cfg.variant, 'add')
        self.mlp_pre = mlp((cfg.fusion_dim, *cfg.control_pre_hidden, width))
        self.fc = nn.Linear(width, width)
        self.mlp_post = nn.Sequential(
            nn.ReLU(), mlp((width, *cfg.control_post_hidden, cfg.action_dim)))

    def forward(self, z_p, latent_decision):
        """Return (action (B, 2) in (-1, 1), z_c = FC(x_pre) before modulation)."""
        z_c = self.fc(self.mlp_pre(z_p))  # (B, 129) -> (B, N_d)
        if self.mode == 'add':
            x_mod = z_c + latent_decision
        elif self.mode == 'mul':
            x_mod = z_c * latent_decision
        else:
            x_mod = z_c
        return torch.tanh(self.mlp_post(x_mod)), z_c  # (B, N_d) -> (B, 2)


class MoNet(nn.Module):
    """The modular end-to-end policy pi = R(P(o), Q(P(o))) and its ablation variants.

    ``cfg.variant``: 'monet' (additive modulation), 'monet_nolgc' (same network, trained with
    lambda_LGC = 0), 'monet_mul' (multiplicative), 'monet_iden' (planning = identity on z_p, so
    h_d = z_p and control works at fusion_dim width; it has no planning parameters), 'vitnet'
    (no planning module; control reads FC(x_pre) unmodulated, latent_decision is None).
    """

    def __init__(self, cfg):
        super().__init__()
        if not isinstance(cfg, ModelConfig):
            raise TypeError(f'MoNet needs a ModelConfig, got {type(cfg).__name__}')
        self.cfg = cfg
        self.perception = Perception(cfg=cfg)
        self.planning = Planning(cfg=cfg) if cfg.variant in (
            'monet', 'monet_nolgc', 'monet_mul') else None
        self.control = Control(cfg=cfg)

    def check_inputs(self, image, topology_map):
        """Raise ``ValueError`` naming the problem when the inputs do not fit ``self.cfg``."""
        cfg = self.cfg
        for name, tensor, shape in (
                ('image', image, (cfg.image_channels, cfg.image_size, cfg.image_size)),
                ('topology_map', topology_map, (cfg.map_channels, cfg.map_size, cfg.map_size))):
            if not isinstance(tensor, torch.Tensor):
                raise ValueError(f'{name}: expected a torch.Tensor, got {type(tensor).__name__}')
            if tensor.dim() != 4 or tuple(tensor.shape[1:]) != shape:
                raise ValueError(f'{name}: expected shape (B, {", ".join(map(str, shape))}), '
                                 f'got {tuple(tensor.shape)}')
            if not tensor.is_floating_point():
                raise ValueError(f'{name}: expected a floating-point tensor, got {tensor.dtype}')
        if image.shape[0] != topology_map.shape[0]:
            raise ValueError(f'image and topology_map batch sizes differ: {image.shape[0]} vs '
                             f'{topology_map.shape[0]}')

    def forward(self, image, topology_map):
        """Run the policy on image (B, 1, S, S) in [-1, 1] and topology_map (B, 3, 64, 64)."""
        # Shape checks are Python control flow; skip them while tracing for ONNX export, where
        # the example inputs have already been checked by the exporter's caller.
        if not torch.jit.is_tracing():
            self.check_inputs(image, topology_map)
        z_p, attention = self.perception(image, topology_map)
        if self.planning is not None:
            latent_decision = self.planning(z_p)
        elif self.cfg.variant == 'monet_iden':
            latent_decision = z_p
        else:
            latent_decision = None
        action, z_c = self.control(z_p, latent_decision)
        return MoNetOutput(action=action, latent_decision=latent_decision, z_p=z_p, z_c=z_c,
                           attention=attention)

    def module_parameters(self):
        """Return {'perception', 'planning', 'control'} -> [(name, parameter)], a partition.

        Names are the full names of ``self.named_parameters()``; planning is empty for vitnet
        and monet_iden, which have no planning parameters.
        """
        groups = {'perception': [], 'planning': [], 'control': []}
        for name, parameter in self.named_parameters():
            groups[name.split('.', 1)[0]].append((name, parameter))
        return groups


# Variants whose control adds h_d to FC(x_pre): a constant in h_d is a bias of that FC.
ADDITIVE_VARIANTS = ('monet', 'monet_nolgc')


def move_latent_mean(model, mean):
    """Move the vector ``mean`` (N_d,) out of h_d into control's FC bias; return the model.

    With additive modulation x_mod = FC(x_pre) + h_d, subtracting ``mean`` from the planning
    read-out's bias and adding it to FC's bias leaves every action unchanged (up to float
    rounding) while h_d loses that constant: its cosine structure becomes that of its variation
    around ``mean``. Refused where it would change the policy: multiplicative modulation, a
    softmax on h_d, or no planning module (docs/model.md).
    """
    cfg = model.cfg
    if cfg.variant not in ADDITIVE_VARIANTS or model.planning is None:
        raise ValueError(f'moving the h_d mean needs additive modulation ({ADDITIVE_VARIANTS}), '
                         f'not variant {cfg.variant!r}')
    if cfg.latent_softmax:
        raise ValueError('moving the h_d mean would change a softmax latent decision')
    mean = torch.as_tensor(mean, dtype=model.planning.readout.bias.dtype).reshape(-1)
    if mean.shape != model.planning.readout.bias.shape:
        raise ValueError(f'mean must have {cfg.latent_dim} values, got {tuple(mean.shape)}')
    with torch.no_grad():
        model.planning.readout.bias.sub_(mean)
        model.control.fc.bias.add_(mean)
    return model


def build_model(cfg: ModelConfig) -> MoNet:
    """Build the network that ``cfg`` describes (weights freshly initialised, train mode)."""
    return MoNet(cfg)
