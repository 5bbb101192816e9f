"""Results on file: where a bench run's JSON goes under the committed results folder.

``monet-ros bench --results DIR`` (``make bench`` passes ``bench_results``) writes
``DIR/<CPU model slug>-<ISA tier>_<YYYY-MM-DD>/<run name>.json``: the tier (``avx2``,
``avx512``, ``amx``) because a virtual machine's CPU may name no model number (two machines
here both said ``AMD EPYC``: an AVX2-only one and an AVX-512 one with VNNI and BF16, int8
and bf16 behave differently on them). The run name is ``--name``, else the
sections joined by ``+`` (``model``, ``model+stack``), or ``bench`` for every section. A file
is never overwritten: a second run of one name on one day and CPU gets ``-2``, ``-3``, ... and
the command prints the path it wrote. The tables in README.md and docs/performance.md are built
from these files by ``monet-ros bench-tables`` (``bench/tables.py``).

Every result carries, beside what ``benchmark`` records (machine, versions, threads, settings,
date), a ``run`` record: the exact command line, the git commit of the checkout (read from
``.git``, no git command runs; the state of the working tree is not recorded), the run name and
an optional ``--note`` (say there when the machine was shared), and ``machine.cpu_flags``, the
ISA summary the figures depend on (avx2, avx512, vnni, amx).
"""
import json
import pathlib
import re


RESULTS_DIR = 'bench_results'
_CPU_NOISE = re.compile(r'\((?:R|TM|tm|r)\)|@.*$|\bCPU\b|\bProcessor\b')


def cpu_slug(model):
    """Return a folder-safe name of a CPU model: ``AMD EPYC`` -> ``AMD-EPYC``.

    The (R), (TM), ``CPU``, ``Processor`` and ``@ clock`` parts are left out; every other run of
    characters outside [A-Za-z0-9] becomes one ``-``.
    """
    slug = re.sub(r'[^A-Za-z0-9]+', '-', _CPU_NOISE.sub(' ', model or '')).strip('-')
    return slug or 'unknown-cpu'


def isa_tier(isa):
    """Return the widest vector ISA of a result: ``amx``, ``avx512``, ``avx2``, else ``''``."""
    flags = cpu_flags(isa)
    return next((tier for tier in ('amx', 'avx512', 'avx2') if flags[tier]), '')


def machine_slug(machine):
    """Return a result's folder name before the date: CPU model slug and ISA tier."""
    tier = isa_tier(machine.get('isa'))
    return f'{cpu_slug(machine.get("cpu"))}-{tier}' if tier else cpu_slug(machine.get('cpu'))


def cpu_flags(isa):
    """Return the ISA summary of a result: avx2, avx512, vnni, amx (from ``machine.isa``)."""
    isa = set(isa or ())
    return {'avx2': 'avx2' in isa, 'avx512': 'avx512f' in isa,
            'vnni': bool(isa & {'avx512_vnni', 'avx_vnni'}),
            'amx': bool(isa & {'amx_tile', 'amx_int8', 'amx_bf16'})}


def run_name(sections, name=None):
    """Return the file name stem of a run: ``name``, the sections joined by ``+``, or bench."""
    stem = name or ('+'.join(sections) if sections else 'bench')
    if not re.fullmatch(r'[A-Za-z0-9][A-Za-z0-9_.+-]*', stem):
        raise ValueError(f'--name must be letters, digits and _ . + - (got {stem!r})')
    return stem


def git_commit(start=None):
    """Return the commit checked out at the repository above ``start``, or None.

    Reads ``.git/HEAD`` and the ref it names (loose or packed); runs no git command.
    """
    here = pathlib.Path(start or pathlib.Path(__file__).resolve().parent)
    for folder in (here, *here.parents):
        git = folder / '.git'
        if git.is_file():     # a worktree or submodule: "gitdir: PATH"
            text = git.read_text(encoding='utf-8').strip()
            if text.startswith('gitdir:'):
                git = (folder / text.split(':', 1)[1].strip()).resolve()
        if git.is_dir():
            return _read_head(git)
    return None


def _read_head(git):
    try:
        head = (git / 'HEAD').read_text(encoding='utf-8').strip()
    except OSError:
        return None
    if not head.startswith('ref:'):
        return head or None
    ref = head.split(':', 1)[1].strip()
    common = git
    if (git / 'commondir').is_file():
        common = (git / (git / 'commondir').read_text(encoding='utf-8').strip()).resolve()
    for base in (git, common):
        loose = base / ref
        if loose.is_file():
            return loose.read_text(encoding='utf-8').strip()
        packed = base / 'packed-refs'
        if packed.is_file():
            for line in packed.read_text(encoding='utf-8').splitlines():
                parts = line.split()
                if len(parts) == 2 and parts[1] == ref:
                    return parts[0]
    return None


def result_path(root, result, stem):
    """Return ``root/<machine slug>_<date>/<stem>.json``, date and CPU those of ``result``."""
    folder = f'{machine_slug(result["machine"])}_{result["date"][:10]}'
    return pathlib.Path(root) / folder / f'{stem}.json'


def write_new(path, result):
    """Write ``result`` as JSON at ``path`` or, when it exists, at ``<stem>-2`` (-3, ...).

    Creates the file exclusively, so two runs never write one file; returns the path written.
    """
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(result, indent=2) + '\n'
    for k in range(1, 1000):
        target = path if k == 1 else path.with_name(f'{path.stem}-{k}{path.suffix}')
        try:
            with open(target, 'x', encoding='utf-8') as f:
                f.write(text)
        except FileExistsError:
            continue
        return target
    raise OSError(f'{path.parent}: 999 results named {path.stem} already; choose --name')
