"""The training sample: the dict every data set yields, and load-time augmentation.

Every data set yields ``{'image': float32 (1, S, S) in [-1, 1], 'map': float32 (3, 64, 64) in
[0, 1], 'action': float32 (2,) [steer, throttle], 'task': int}``. ``task`` (-1 = unknown) never
reaches a loss: the trainer reads it only for the validation h_d score and, when
``data.balance_tasks`` is on, to weight the sampling (docs/model.md).
"""
import numpy as np
import torch
from torch.utils.data import Dataset

# Task ids of every data set: the simulator's labels (monet_ros/sim/tasks.py), in order.
TASK_NAMES = ('ST', 'SI', 'LT', 'RT', 'CA')
UNKNOWN_TASK = -1


class AugmentedDataset(Dataset):
    """Base class: optional load-time augmentation seeded by (seed, epoch, index)."""

    def __init__(self, *, augment=None, augment_seed=0):
        self.augment = augment
        self.augment_seed = int(augment_seed)
        self.epoch = 0

    def set_epoch(self, epoch):
        """Choose the epoch, so each epoch draws fresh but reproducible augmentations."""
        self.epoch = int(epoch)

    def _augmented(self, index, image, action):
        if self.augment is None:
            return image, action
        rng = np.random.default_rng([self.augment_seed, self.epoch, int(index)])
        image, action, _ = self.augment(image, action, rng)
        return image, action


def make_sample(image, topology_map, action, task=UNKNOWN_TASK):
    """Pack float32 numpy arrays into the sample dict (image (1,S,S), map (3,64,64))."""
    return {
        'image': torch.from_numpy(np.ascontiguousarray(image, dtype=np.float32)),
        'map': torch.from_numpy(np.ascontiguousarray(topology_map, dtype=np.float32)),
        'action': torch.from_numpy(np.ascontiguousarray(action, dtype=np.float32)),
        'task': int(task),
    }
