"""The on-disk data set format: a directory of memory-mapped .npy arrays plus a manifest.

Layout (``build-dataset`` writes it, the trainer reads it)::

    DIR/manifest.json              format, version, sizes, per-split counts, task names, meta
    DIR/<split>/images.npy         uint8 (N, S, S)      to_uint8(preprocess_image(frame))
    DIR/<split>/maps.npy           uint8 (N, 64, 64, 3) topology map, rgb8 as published
    DIR/<split>/actions.npy        float32 (N, 2)       [steer, throttle], each in [-1, 1]
    DIR/<split>/stamps.npy         int64 (N,)           camera stamp, ns
    DIR/<split>/tasks.npy          int8 (N,)            task id for evaluation only, -1 unknown
    DIR/<split>/interventions.npy  uint8 (N,)           1: the label is a person's or the
                                                        controller's command (an intervention)
    DIR/<split>/triggers.npy       int8 (N,)            index into the manifest's
                                                        trigger_names; 0 ('') not a snapshot

Version 2 added interventions and triggers; a version-1 directory still loads, as frames that
are no intervention and come from no snapshot.

Images are stored as uint8 and scaled back to [-1, 1] at load: a 1/255 quantisation of the
[0, 1] range (2/255 in [-1, 1]). preprocess_image itself produces exactly these levels (it scales
a uint8 resize), so storing its output loses nothing. Maps are scaled by 1/255 to [0, 1].
"""
import json
import os
import pathlib
import shutil
import tempfile
import time

import numpy as np

from monet_ros.training.samples import AugmentedDataset, make_sample

FORMAT = 'monet_ros.shards'
VERSION = 2
# Versions this code reads (1: before interventions and triggers).
READS_VERSIONS = (1, 2)
# Arrays a version-1 directory lacks, and the value each of its rows reads as.
_ADDED_IN_2 = {'interventions': 0, 'triggers': 0}
SPLITS = ('train', 'val')
MANIFEST = 'manifest.json'
# Fixed .npy header size, so the header can be rewritten in place with the final row count.
_HEADER_BYTES = 256


class ShardError(ValueError):
    """A shard directory that is missing, incomplete or inconsistent."""


def _array_specs(image_size, map_size):
    """Name -> (dtype, per-row shape) of every array of a split."""
    return {
        'images': (np.dtype(np.uint8), (image_size, image_size)),
        'maps': (np.dtype(np.uint8), (map_size, map_size, 3)),
        'actions': (np.dtype(np.float32), (2,)),
        'stamps': (np.dtype(np.int64), ()),
        'tasks': (np.dtype(np.int8), ()),
        'interventions': (np.dtype(np.uint8), ()),
        'triggers': (np.dtype(np.int8), ()),
    }


def _npy_header(dtype, shape):
    """Return a version-1.0 .npy header of exactly _HEADER_BYTES bytes."""
    text = "{'descr': %r, 'fortran_order': False, 'shape': %r, }" % (
        np.lib.format.dtype_to_descr(dtype), tuple(shape))
    body_len = _HEADER_BYTES - 10  # magic (6) + version (2) + header length (2)
    text = text.ljust(body_len - 1) + '\n'
    if len(text) != body_len:
        raise ShardError(f'npy header for shape {shape} does not fit {_HEADER_BYTES} bytes')
    return b'\x93NUMPY\x01\x00' + body_len.to_bytes(2, 'little') + text.encode('latin1')


class _GrowingNpy:
    """An .npy file appended row by row; the header gets the true row count on close."""

    def __init__(self, path, dtype, row_shape):
        self.path = path
        self.dtype = dtype
        self.row_shape = tuple(row_shape)
        self.rows = 0
        self.file = open(path, 'wb')
        self.file.write(_npy_header(dtype, (0, *self.row_shape)))

    def append(self, block):
        block = np.ascontiguousarray(block, dtype=self.dtype)
        self.file.write(block.tobytes())
        self.rows += block.shape[0]

    def close(self):
        self.file.seek(0)
        self.file.write(_npy_header(self.dtype, (self.rows, *self.row_shape)))
        self.file.flush()
        os.fsync(self.file.fileno())
        self.file.close()


class ShardWriter:
    """Write a shard directory into a temporary sibling, renamed into place only when complete.

    Use as a context manager: leaving the block normally finalises (headers, manifest, fsync,
    rename); an exception removes the temporary directory. A killed process leaves only a
    ``.DIR.partial-*`` sibling without a manifest, which nothing mistakes for a data set.
    """

    def __init__(self, out_dir, *, image_size=224, map_size=64, task_names=None, meta=None,
                 overwrite=False, trigger_names=('',)):
        self.out_dir = pathlib.Path(out_dir)
        if self.out_dir.exists() and not overwrite:
            raise ShardError(f'{self.out_dir}: already exists (pass overwrite=True to replace)')
        self.image_size = int(image_size)
        self.map_size = int(map_size)
        self.task_names = list(task_names) if task_names is not None else None
        # triggers.npy holds indices into these; the first is '' (no snapshot).
        self.trigger_names = [str(t) for t in trigger_names]
        if not self.trigger_names or self.trigger_names[0] != '' or \
                len(set(self.trigger_names)) != len(self.trigger_names) or \
                len(self.trigger_names) > 128:
            raise ShardError(f"trigger_names must start with '' and be at most 128 distinct "
                             f'names, got {self.trigger_names}')
        self.meta = dict(meta or {})
        self.overwrite = overwrite
        self.specs = _array_specs(self.image_size, self.map_size)
        self.out_dir.parent.mkdir(parents=True, exist_ok=True)
        self.tmp_dir = pathlib.Path(tempfile.mkdtemp(
            prefix=f'.{self.out_dir.name}.partial-', dir=self.out_dir.parent))
        self._files = {}
        self._closed = False

    def _split_files(self, split):
        if split not in SPLITS:
            raise ShardError(f'split must be one of {SPLITS}, got {split!r}')
        if split not in self._files:
            (self.tmp_dir / split).mkdir()
            self._files[split] = {
                name: _GrowingNpy(self.tmp_dir / split / f'{name}.npy', dtype, shape)
                for name, (dtype, shape) in self.specs.items()}
        return self._files[split]

    def append_batch(self, split, *, images, maps, actions, stamps, tasks=None,
                     interventions=None, triggers=None):
        """Append N samples: images uint8 (N,S,S), maps uint8 (N,M,M,3), actions (N,2), stamps.

        ``interventions`` (N,) bool and ``triggers`` (N,) indices into ``trigger_names``
        default to no intervention and no snapshot.
        """
        if self._closed:
            raise ShardError('ShardWriter is closed')
        images = np.asarray(images)
        n = images.shape[0] if images.ndim else 0
        tasks = np.full(n, -1) if tasks is None else np.asarray(tasks)
        interventions = np.zeros(n, bool) if interventions is None else \
            np.asarray(interventions)
        triggers = np.zeros(n, np.int8) if triggers is None else np.asarray(triggers)
        arrays = {'images': images, 'maps': np.asarray(maps), 'actions': np.asarray(actions),
                  'stamps': np.asarray(stamps), 'tasks': tasks,
                  'interventions': interventions, 'triggers': triggers}
        for name, (dtype, shape) in self.specs.items():
            a = arrays[name]
            if a.shape != (n, *shape):
                raise ShardError(f'{name}: expected shape {(n, *shape)}, got {a.shape}')
            if name in ('images', 'maps') and a.dtype != np.uint8:
                raise ShardError(f'{name}: expected uint8 (use to_uint8(preprocess_image(...)) '
                                 f'for images), got {a.dtype}')
        actions = arrays['actions'].astype(np.float32)
        if not np.all(np.isfinite(actions)) or np.any(np.abs(actions) > 1.0):
            raise ShardError('actions must be finite and within [-1, 1]')
        if np.any(tasks < -1) or np.any(tasks > 127):
            raise ShardError('tasks must be in [-1, 127] (-1 = unknown)')
        if not np.all((interventions == 0) | (interventions == 1)):
            raise ShardError('interventions must be booleans (0 or 1)')
        if np.any(triggers < 0) or np.any(triggers >= len(self.trigger_names)):
            raise ShardError(f'triggers must index trigger_names (0 to '
                             f'{len(self.trigger_names) - 1})')
        files = self._split_files(split)
        for name, a in arrays.items():
            files[name].append(a)

    def append(self, split, *, image, topology_map, action, stamp, task=-1,
               intervention=False, trigger=0):
        """Append one sample (image uint8 (S,S), topology_map uint8 (M,M,3), action (2,))."""
        self.append_batch(split, images=np.asarray(image)[None],
                          maps=np.asarray(topology_map)[None],
                          actions=np.asarray(action, dtype=np.float32)[None],
                          stamps=np.asarray([stamp], dtype=np.int64),
                          tasks=np.asarray([task]),
                          interventions=np.asarray([bool(intervention)]),
                          triggers=np.asarray([trigger]))

    def close(self):
        """Finalise: fix headers, write the manifest, fsync, then rename into place."""
        if self._closed:
            return self.out_dir
        for split in SPLITS:
            self._split_files(split)  # an empty split is still a valid, empty split
        splits = {}
        for split, files in self._files.items():
            for f in files.values():
                f.close()
            splits[split] = {'count': files['images'].rows}
        manifest = {
            'format': FORMAT, 'version': VERSION,
            'image_size': self.image_size, 'map_size': self.map_size,
            'splits': splits, 'task_names': self.task_names,
            'trigger_names': self.trigger_names,
            'created_unix': time.time(), 'meta': self.meta,
        }
        # The manifest is written last: its presence marks the directory complete.
        with open(self.tmp_dir / MANIFEST, 'w', encoding='utf-8') as f:
            json.dump(manifest, f, indent=2)
            f.flush()
            os.fsync(f.fileno())
        if self.out_dir.exists() and self.overwrite:
            old = self.out_dir.with_name(f'.{self.out_dir.name}.old-{os.getpid()}')
            os.replace(self.out_dir, old)
            os.replace(self.tmp_dir, self.out_dir)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(self.tmp_dir, self.out_dir)
        self._closed = True
        return self.out_dir

    def abort(self):
        """Drop everything written so far (the output directory is never created)."""
        for files in self._files.values():
            for f in files.values():
                if not f.file.closed:
                    f.file.close()
        shutil.rmtree(self.tmp_dir, ignore_errors=True)
        self._closed = True

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close()
        else:
            self.abort()
        return False


def read_manifest(shard_dir):
    """Return the validated manifest of ``shard_dir`` or raise ShardError naming the problem."""
    shard_dir = pathlib.Path(shard_dir)
    path = shard_dir / MANIFEST
    if not shard_dir.is_dir():
        raise ShardError(f'{shard_dir}: not a directory')
    if not path.is_file():
        raise ShardError(f'{path}: missing (an incomplete or foreign directory, not a data set)')
    try:
        manifest = json.loads(path.read_text(encoding='utf-8'))
    except (OSError, ValueError) as exc:
        raise ShardError(f'{path}: unreadable manifest ({exc})') from None
    if not isinstance(manifest, dict) or manifest.get('format') != FORMAT:
        raise ShardError(f'{path}: not a {FORMAT} manifest')
    if manifest.get('version') not in READS_VERSIONS:
        raise ShardError(f'{path}: unsupported version {manifest.get("version")!r} '
                         f'(this code reads versions {", ".join(map(str, READS_VERSIONS))})')
    for key in ('image_size', 'map_size', 'splits'):
        if key not in manifest:
            raise ShardError(f'{path}: missing key {key!r}')
    return manifest


class ShardDataset(AugmentedDataset):
    """One split of a shard directory as sample dicts (see data.py), arrays memory-mapped."""

    def __init__(self, shard_dir, split='train', augment=None, *, augment_seed=0):
        super().__init__(augment=augment, augment_seed=augment_seed)
        self.shard_dir = pathlib.Path(shard_dir)
        self.manifest = read_manifest(self.shard_dir)
        if split not in self.manifest['splits']:
            raise ShardError(f'{self.shard_dir}: no split {split!r} '
                             f'(has {sorted(self.manifest["splits"])})')
        self.split = split
        self.image_size = int(self.manifest['image_size'])
        self.map_size = int(self.manifest['map_size'])
        self.task_names = self.manifest.get('task_names')
        self.trigger_names = self.manifest.get('trigger_names') or ['']
        count = int(self.manifest['splits'][split]['count'])
        self.arrays = {}
        for name, (dtype, shape) in _array_specs(self.image_size, self.map_size).items():
            if self.manifest['version'] == 1 and name in _ADDED_IN_2:
                self.arrays[name] = np.full(count, _ADDED_IN_2[name], dtype=dtype)
                continue
            path = self.shard_dir / split / f'{name}.npy'
            try:
                a = np.load(path, mmap_mode='r', allow_pickle=False)
            except FileNotFoundError:
                raise ShardError(f'{path}: missing') from None
            except (OSError, ValueError) as exc:
                raise ShardError(f'{path}: unreadable ({exc})') from None
            if a.dtype != dtype or a.shape != (count, *shape):
                raise ShardError(f'{path}: expected {dtype} {(count, *shape)} from the manifest, '
                                 f'got {a.dtype} {a.shape}')
            self.arrays[name] = a

    def __len__(self):
        return self.arrays['images'].shape[0]

    @property
    def tasks(self):
        """Task id per sample (int8, -1 unknown), for evaluation hooks."""
        return self.arrays['tasks']

    @property
    def interventions(self):
        """Per sample, whether its label is an intervention's (uint8 0/1), for the sampler."""
        return self.arrays['interventions']

    @property
    def triggers(self):
        """The snapshot trigger of each sample's bag ('' for none), as an array of names."""
        return np.asarray(self.trigger_names, dtype=object)[np.asarray(self.arrays['triggers'])]

    def __getitem__(self, index):
        if not 0 <= index < len(self):
            raise IndexError(f'index {index} out of range for {len(self)} samples')
        # uint8 -> [-1, 1]: the inverse of preprocess.to_uint8 (quantised to 2/255 steps).
        image = self.arrays['images'][index].astype(np.float32)[None] * (2.0 / 255.0) - 1.0
        # (M, M, 3) uint8 -> (3, M, M) float in [0, 1]
        topology_map = self.arrays['maps'][index].transpose(2, 0, 1).astype(np.float32) / 255.0
        action = np.array(self.arrays['actions'][index], dtype=np.float32)
        image, action = self._augmented(index, image, action)
        return make_sample(image, topology_map, action, int(self.arrays['tasks'][index]))
