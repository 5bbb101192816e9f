"""One seeding helper for python, numpy and torch, and the RNG snapshot a checkpoint carries."""
import random

import numpy as np
import torch


def seed_everything(seed):
    """Seed python's ``random``, numpy's global RNG and torch's CPU RNG with ``seed``."""
    seed = int(seed)
    if not 0 <= seed < 2 ** 32:
        raise ValueError(f'seed must be in [0, 2**32), got {seed}')
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def get_rng_state():
    """Snapshot every global RNG as plain types and tensors (safe for ``weights_only`` loads)."""
    version, mt_state, gauss = random.getstate()
    kind, keys, pos, has_gauss, cached = np.random.get_state()
    return {
        'python': [version, list(mt_state), gauss],
        # numpy's key array becomes a tensor: weights_only loading refuses numpy arrays.
        'numpy': [kind, torch.from_numpy(keys.astype(np.int64)), int(pos), int(has_gauss),
                  float(cached)],
        'torch': torch.get_rng_state(),
    }


def set_rng_state(state):
    """Restore a snapshot made by :func:`get_rng_state`."""
    version, mt_state, gauss = state['python']
    random.setstate((version, tuple(mt_state), gauss))
    kind, keys, pos, has_gauss, cached = state['numpy']
    np.random.set_state((kind, keys.numpy().astype(np.uint32), pos, has_gauss, cached))
    torch.set_rng_state(state['torch'])
