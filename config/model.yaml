# ModelConfig (monet_ros/model/config.py): the paper's final MoNet. Defaults here equal the
# dataclass's (test/test_model.py checks it); override per run, e.g. variant: vitnet.
# One of monet, vitnet, monet_mul, monet_iden, monet_nolgc (paper section 4.2).
variant: monet
# Observation: grayscale image S x S, topology map 3 x 64 x 64.
image_channels: 1
image_size: 224
map_channels: 3
map_size: 64
# CNN trunk width (image and map); 224 -> 6 x 6 = 36 tokens of 64 dims.
cnn_channels: 64
# Learned positional channels concatenated to every token (64 + 1 = 65).
pos_channels: 1
# Encoder blocks (perception and planning): dropout, MLP hidden = ratio * width, head width.
attn_dropout: 0.3
mlp_ratio: 2.0
attn_dim: 64
# z_M width; z_p = [z_att (65), z_M (64)] = 129.
map_feature_dim: 64
# Planning: each z_p scalar -> a token of this width; read-out 'mean' (authors) or 'flatten'.
planning_token_dim: 64
planning_readout: mean
# Planning normalisation: 'token' (paper: pre-LN per token) or 'matrix' (authors' release: one
# LayerNorm over the whole token matrix, and one after attention).
planning_norm: token
# Latent decision h_d (N_d) and the optional softmax with temperature on it (off: paper).
latent_dim: 16
latent_softmax: false
latent_temperature: 1.0
# Control: MLP_pre hidden sizes; MLP_post hidden sizes ([] = ReLU -> Linear(N_d -> 2)).
control_pre_hidden: [256, 256]
control_post_hidden: []
action_dim: 2
