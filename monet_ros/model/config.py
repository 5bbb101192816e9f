"""Typed configuration of the MoNet network family; defaults are the paper's final model."""
from dataclasses import dataclass

# The config switch of paper section 4.2. NoLGC is MoNet's network trained with lambda_LGC = 0,
# so it differs from 'monet' only in the loss weight (see TrainConfig / losses).
VARIANTS = ('monet', 'vitnet', 'monet_mul', 'monet_iden', 'monet_nolgc')
# How the planning encoder's 129 output tokens become h_d: mean-pool then Linear(65 -> N_d)
# (authors' release), or flatten all tokens then Linear(129 * 65 -> N_d).
PLANNING_READOUTS = ('mean', 'flatten')
# How the planning block normalises its 129 tokens: 'token' is the pre-LayerNorm encoder block
# of the paper (each token normalised on its own, before attention and before the MLP);
# 'matrix' is the authors' release: one LayerNorm over the whole (129, 65) token matrix before
# attention and one more after the attention residual (docs/model.md).
PLANNING_NORMS = ('token', 'matrix')

# The three conv blocks of the CNN trunk as (kernel, stride, padding) per layer, in order:
# conv7x7/2 p3, maxpool3/2 p0, conv3x3/1 p1, maxpool3/2 p0, conv3x3/2 p1, maxpool3/2 p0.
# 224 -> 112 -> 55 -> 55 -> 27 -> 14 -> 6 (image); 64 -> 32 -> 15 -> 15 -> 7 -> 4 -> 1 (map).
CNN_LAYERS = ((7, 2, 3), (3, 2, 0), (3, 1, 1), (3, 2, 0), (3, 2, 1), (3, 2, 0))


def cnn_output_side(size):
    """Side length of the CNN trunk's output for a square input of side ``size`` (conv arithmetic).

    Raises ``ValueError`` when the input is too small to leave at least one output cell.
    """
    side = int(size)
    for kernel, stride, padding in CNN_LAYERS:
        side = (side + 2 * padding - kernel) // stride + 1
        if side < 1:
            raise ValueError(f'input side {size} is too small for the CNN trunk (needs >= 1 '
                             f'output cell after every layer)')
    return side


@dataclass
class ModelConfig:
    """Every dimension of the network; the defaults reproduce the paper (docs/model.md)."""

    variant: str = 'monet'
    # Observation.
    image_channels: int = 1
    image_size: int = 224
    map_channels: int = 3
    map_size: int = 64
    # CNN trunk (same three conv blocks for image and map).
    cnn_channels: int = 64
    # Perception transformer: tokens of cnn_channels dims + a learned positional channel.
    pos_channels: int = 1
    attn_dropout: float = 0.3
    mlp_ratio: float = 2.0
    # Width of the single attention head (d_k of Q, K, V); the authors use 64.
    attn_dim: int = 64
    # Map feature z_M.
    map_feature_dim: int = 64
    # Planning transformer: each scalar of z_p becomes a token of this width (+ pos channels).
    planning_token_dim: int = 64
    planning_readout: str = 'mean'
    planning_norm: str = 'token'
    # Latent decision h_d.
    latent_dim: int = 16
    # Optional softmax-with-temperature on h_d (authors' release); off by default (paper).
    latent_softmax: bool = False
    latent_temperature: float = 1.0
    # Control: MLP_pre hidden sizes, MLP_post hidden sizes (empty = ReLU -> Linear(N_d -> 2)).
    control_pre_hidden: tuple = (256, 256)
    control_post_hidden: tuple = ()
    action_dim: int = 2

    def __post_init__(self):
        if self.variant not in VARIANTS:
            raise ValueError(f'model.variant {self.variant!r} is not one of {VARIANTS}')
        if self.planning_readout not in PLANNING_READOUTS:
            raise ValueError(f'model.planning_readout {self.planning_readout!r} is not one of '
                             f'{PLANNING_READOUTS}')
        if self.planning_norm not in PLANNING_NORMS:
            raise ValueError(f'model.planning_norm {self.planning_norm!r} is not one of '
                             f'{PLANNING_NORMS}')
        if self.latent_temperature <= 0:
            raise ValueError('model.latent_temperature must be > 0')
        for name in ('image_channels', 'image_size', 'map_channels', 'map_size', 'cnn_channels',
                     'pos_channels', 'map_feature_dim', 'planning_token_dim', 'latent_dim',
                     'attn_dim', 'action_dim'):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f'model.{name} must be a positive integer, got {value!r}')
        if not 0.0 <= self.attn_dropout < 1.0:
            raise ValueError(f'model.attn_dropout must be in [0, 1), got {self.attn_dropout!r}')
        if self.mlp_ratio <= 0:
            raise ValueError(f'model.mlp_ratio must be > 0, got {self.mlp_ratio!r}')
        self.control_pre_hidden = tuple(int(x) for x in self.control_pre_hidden)
        self.control_post_hidden = tuple(int(x) for x in self.control_post_hidden)
        if any(x < 1 for x in self.control_pre_hidden + self.control_post_hidden):
            raise ValueError('model.control_pre_hidden / control_post_hidden sizes must be >= 1')
        # Fail here, with the field's name, rather than deep inside a forward.
        for name in ('image_size', 'map_size'):
            try:
                cnn_output_side(getattr(self, name))
            except ValueError as exc:
                raise ValueError(f'model.{name}: {exc}') from None

    @property
    def token_dim(self):
        """Width of a perception token: CNN channels plus the positional channel(s)."""
        return self.cnn_channels + self.pos_channels

    @property
    def fusion_dim(self):
        """Width of z_p = [z_att, z_M] (129 with the defaults)."""
        return self.token_dim + self.map_feature_dim

    @property
    def token_grid(self):
        """Side of the perception token grid (6 at image_size 224); T = token_grid ** 2."""
        return cnn_output_side(self.image_size)

    @property
    def num_tokens(self):
        """Number of perception tokens T (36 at image_size 224)."""
        return self.token_grid ** 2

    @property
    def map_grid(self):
        """Side of the map CNN's output (1 at map_size 64)."""
        return cnn_output_side(self.map_size)

    @property
    def decision_dim(self):
        """Width of the top-down signal that meets FC(x_pre): N_d, or fusion_dim for monet_iden.

        MoNet-Iden's planning is the identity on z_p, so its "latent decision" is z_p itself and
        FC maps to fusion_dim to make the addition x_mod = FC(x_pre) + z_p well defined.
        """
        return self.fusion_dim if self.variant == 'monet_iden' else self.latent_dim

    @property
    def has_planning(self):
        """Whether the variant has a planning module producing a latent decision."""
        return self.variant != 'vitnet'
