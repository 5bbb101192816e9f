"""Typed configuration of the MoNet network family; defaults are the paper's final model."""
from dataclasses import dataclass

# The config switch of paper section 4.2. NoLGC is MoNet's network trained with lambda_LGC = 0,
# so it differs from 'monet' only in the loss weight (see TrainConfig / losses).
VARIANTS = ('monet', 'vitnet', 'monet_mul', 'monet_iden', 'monet_nolgc')


@dataclass
class ModelConfig:
    """Every dimension of the network; the defaults reproduce the paper (MONET_SPEC.md)."""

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
    # Map feature z_M.
    map_feature_dim: int = 64
    # Planning transformer: each scalar of z_p becomes a token of this width (+ pos channels).
    planning_token_dim: int = 64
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
        if self.latent_temperature <= 0:
            raise ValueError('model.latent_temperature must be > 0')
        self.control_pre_hidden = tuple(int(x) for x in self.control_pre_hidden)
        self.control_post_hidden = tuple(int(x) for x in self.control_post_hidden)

    @property
    def token_dim(self):
        """Width of a perception token: CNN channels plus the positional channel(s)."""
        return self.cnn_channels + self.pos_channels

    @property
    def fusion_dim(self):
        """Width of z_p = [z_att, z_M] (129 with the defaults)."""
        return self.token_dim + self.map_feature_dim

    @property
    def has_planning(self):
        """Whether the variant has a planning module producing a latent decision."""
        return self.variant != 'vitnet'
