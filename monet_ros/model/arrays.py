"""Input handling shared by the interpretation modules: tensors or arrays in, checked numpy out."""
import numpy as np


def as_numpy(array):
    """Return ``array`` as a numpy array; torch tensors are detached and moved to the CPU."""
    if hasattr(array, 'detach'):
        array = array.detach().cpu().numpy()
    return np.asarray(array)


def feature_matrix(features, labels, *, error=ValueError, allow_empty=True):
    """Return ``(x float64 (N, D), labels as str (N,))``, or raise ``error`` saying what is wrong.

    The features must be a finite numeric (N, D) matrix with D > 0 (and N > 0 unless
    ``allow_empty``), with one label per row.
    """
    x = as_numpy(features)
    if x.ndim != 2 or x.shape[1] == 0 or (x.shape[0] == 0 and not allow_empty):
        kind = 'an' if allow_empty else 'a non-empty'
        raise error(f'features must be {kind} (N, D) matrix, got shape {x.shape}')
    if x.dtype.kind not in 'iuf':
        raise error(f'features must be numbers, got dtype {x.dtype}')
    x = x.astype(np.float64)
    if not np.all(np.isfinite(x)):
        raise error('features contain non-finite values')
    y = np.asarray([str(s) for s in as_numpy(labels).reshape(-1)])
    if y.shape[0] != x.shape[0]:
        raise error(f'{x.shape[0]} feature rows but {y.shape[0]} labels')
    return x, y
