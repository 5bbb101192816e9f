"""Data sets for training: a synthetic one with a learnable answer, and the choice of data set.

The sample dict and the augmentation base class live in training/samples.py; shard directories
written by build-dataset are read by training/shards.py.
"""
import numpy as np

from monet_ros.training.samples import AugmentedDataset, make_sample, TASK_NAMES


class SyntheticDataset(AugmentedDataset):
    """Procedural samples whose action is a simple function of the inputs.

    The image is a bright vertical road stripe on a dark background, offset ``off`` px from the
    centre column; steering is ``-off / (S / 2)`` (road on the right -> steer right, the same
    convention as augment.py, so a shift of ``dx`` px changes the answer by ``-2 dx / S``:
    ``steer_per_px = 2 / S`` keeps augmented samples exact). The map's red route bends toward
    column ``32 + 20 q``; throttle is ``0.4 + 0.3 q``. Sample ``i`` depends only on
    ``(seed, i)``.
    """

    def __init__(self, n, seed=0, image_size=224, *, map_size=64, augment=None, noise=0.05):
        super().__init__(augment=augment, augment_seed=seed)
        if n <= 0:
            raise ValueError(f'SyntheticDataset needs n > 0, got {n}')
        if image_size < 16:
            raise ValueError(f'SyntheticDataset needs image_size >= 16, got {image_size}')
        self.n = int(n)
        self.seed = int(seed)
        self.image_size = int(image_size)
        self.map_size = int(map_size)
        self.noise = float(noise)

    @property
    def steer_per_px(self):
        """The augmentation gain that keeps shifted samples consistent with the answer."""
        return 2.0 / self.image_size

    def __len__(self):
        return self.n

    def raw(self, index):
        """Return (image (1,S,S), map (3,M,M), action (2,), task) before augmentation."""
        if not 0 <= index < self.n:
            raise IndexError(f'index {index} out of range for {self.n} samples')
        rng = np.random.default_rng([self.seed, int(index)])
        size = self.image_size
        steer = float(rng.uniform(-0.6, 0.6))
        offset = -steer * size / 2.0
        centre = (size - 1) / 2.0 + offset
        cols = np.arange(size, dtype=np.float32)
        profile = np.exp(-((cols - centre) / (size / 10.0)) ** 2)
        rows = np.linspace(0.7, 1.0, size, dtype=np.float32)[:, None]
        image = 2.0 * rows * profile[None, :] - 1.0
        image = image + self.noise * rng.standard_normal((size, size)).astype(np.float32)
        image = np.clip(image, -1.0, 1.0)[None]  # (S, S) -> (1, S, S)

        q = float(rng.uniform(-1.0, 1.0))
        m = self.map_size
        topology_map = np.zeros((3, m, m), dtype=np.float32)
        centre_col = m // 2
        topology_map[:, :, centre_col - 1:centre_col + 1] = 1.0  # white road graph
        for row in range(m):
            # The route leaves the ego (bottom centre) and bends toward 32 + 20 q at the top.
            col = int(round(centre_col + 20 * q * (1.0 - row / (m - 1)) ** 2))
            topology_map[0, row, max(col - 1, 0):col + 1] = 1.0
            topology_map[1:, row, max(col - 1, 0):col + 1] = 0.0
        topology_map[1, m - 6:m - 2, centre_col - 2:centre_col + 2] = 1.0  # green ego
        throttle = 0.4 + 0.3 * q

        if steer > 0.25:
            task = TASK_NAMES.index('LT')
        elif steer < -0.25:
            task = TASK_NAMES.index('RT')
        else:
            task = TASK_NAMES.index('ST')
        action = np.array([steer, throttle], dtype=np.float32)
        return image.astype(np.float32), topology_map, action, task

    def __getitem__(self, index):
        image, topology_map, action, task = self.raw(index)
        image, action = self._augmented(index, image, action)
        return make_sample(image, topology_map, action, task)


def build_datasets(train_cfg):
    """Return (train, val) data sets for a TrainConfig: synthetic, or a shard directory.

    Only the training split is augmented. Raises ValueError (ShardError) when the shards do not
    match the model's input size.
    """
    from monet_ros.training.augment import ShiftAugment
    data, size = train_cfg.data, train_cfg.model.image_size
    augment = ShiftAugment(data.augment) if data.augment.enabled else None
    if augment is not None and data.augment.max_shift_px >= size:
        # Checked here, not on the first near-straight sample deep inside training.
        raise ValueError(f'data.augment.max_shift_px={data.augment.max_shift_px} does not fit '
                         f'model.image_size={size}')
    if data.source == 'synthetic':
        train = SyntheticDataset(data.synthetic_train_size, seed=train_cfg.seed, image_size=size,
                                 augment=augment)
        # Another seed: validation samples are not training samples.
        val = SyntheticDataset(data.synthetic_val_size, seed=train_cfg.seed + 1,
                               image_size=size)
        return train, val
    from monet_ros.training.shards import ShardDataset, ShardError
    train = ShardDataset(data.source, 'train', augment, augment_seed=train_cfg.seed)
    if train.image_size != size:
        raise ShardError(f'{data.source}: images are {train.image_size} px, the model expects '
                         f'model.image_size={size}')
    if train.map_size != train_cfg.model.map_size:
        raise ShardError(f'{data.source}: maps are {train.map_size} px, the model expects '
                         f'model.map_size={train_cfg.model.map_size}')
    return train, ShardDataset(data.source, 'val')
