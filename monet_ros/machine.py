"""What this machine's CPU is: its model name and ISA flags, read once from /proc/cpuinfo.

One reader for the bench's machine record, backend auto's cache key (model/backend_choice.py)
and training's ``precision: auto`` (training/config.py).
"""
import functools
import platform

CPUINFO = '/proc/cpuinfo'


@functools.lru_cache(maxsize=None)
def _cpuinfo(path):
    """Return (model name or '', set of flags) of the first CPU listed in ``path``."""
    model, flags = '', set()
    try:
        with open(path, encoding='utf-8', errors='replace') as f:
            for line in f:
                key, _, value = line.partition(':')
                key = key.strip()
                if key in ('model name', 'Model', 'Hardware') and value.strip() and not model:
                    model = value.strip()
                elif key in ('flags', 'Features') and not flags:
                    flags = set(value.split())
    except OSError:
        pass
    return model, frozenset(flags)


def cpu_model(path=CPUINFO):
    """Return the CPU's model name (/proc/cpuinfo), else what the platform module says."""
    return _cpuinfo(path)[0] or platform.processor() or platform.machine() or 'unknown'


def cpu_flags(path=CPUINFO):
    """Return the CPU's ISA flags (x86 ``flags``, Arm ``Features``); empty when unknown."""
    return _cpuinfo(path)[1]
