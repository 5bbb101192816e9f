"""``monet-ros bench-tables``: the speed tables of the docs, rebuilt from committed result files.

A generated table sits between two comments that name its kind and the result file(s) it is
built from (paths relative to the repository root)::

    <!-- bench-table: model from bench_results/AMD-EPYC-avx2_2026-12-23/model.json -->
    ...                      (the table and a line naming the file, the command and machine)
    <!-- /bench-table -->

``monet-ros bench-tables`` rewrites what lies between them (``TABLES`` has the kinds);
``--check`` writes nothing and exits 1 when a table differs from what its files give, or when a
speed figure of the text has no file behind it.

A speed figure is a number followed by ms, us (or µs), Hz, fps, frames/s, GFLOP/s, GOP/s, TOP/s,
MiB/s, or an ``x`` speed-up (``2.93x``, ``1.46-1.47x``, ``1.33x [0.97-1.52]``), and every number
of a hand-written table whose header names such a unit. Each must lie in a generated table, or
appear, as rounded in the text, in a result file named in its section (between two headings):
by a table marker, by ``<!-- bench-figures: FILE ... -->``, or by its path in the text. A
figure in us also matches a file's value in ms. ``DOCUMENTS`` says which parts of README.md are
checked (its speed sections, and any paragraph that names ``monet-ros bench`` or a result
file) and which figures of docs/performance.md are settings of the runs, not measurements.
Fenced code, inline code and comments are not read for figures.
"""
import json
import pathlib
import re
import shlex
import sys


# ----- the documents ---------------------------------------------------------------------------
# file (relative to the root) -> what of it is checked for figures: 'sections', a pattern of the
# headings whose sections are read whole (None: the whole file; paragraphs naming a bench command
# or a result file are read anywhere), and 'settings', figures that are settings of the runs or
# design constants quoted beside the figures, with why (not measurements, so no file holds them).
DOCUMENTS = {
    'README.md': {'sections': r'Speed\b|Benchmarks\b', 'settings': {}},
    'docs/performance.md': {'sections': None, 'settings': {
        '30 Hz': 'the camera rate, --stack-rate (the D435i streams at 30 Hz)',
        '60 Hz': 'the camera rate of the stretch runs, --stack-rate 60',
        '50 Hz': "the serial bridge's keep-alive rate (docs/safety.md)",
        '20 ms': 'the period of the 50 Hz keep-alive',
        '10 ms': 'half the keep-alive period: the average wait for the next tick',
        '5 ms': "issue 11's margin: end-to-end p99 <= the model's p50 + 5 ms",
    }},
}
ROOT = pathlib.Path(__file__).resolve().parents[2]

BEGIN = re.compile(r'<!-- bench-table: (?P<kind>[\w-]+) from (?P<files>.*?) -->')
END = '<!-- /bench-table -->'
RESULT_PATH = re.compile(r'bench_results/[\w.+-]+/[\w.+-]+\.json')

_NUM = r'\d+(?:\.\d+)?'
_UNIT = r'ms|us|µs|Hz|fps|frames/s|GFLOP/s|GOP/s|TOP/s|MiB/s'
FIGURE = re.compile(
    rf'(?<![\w.-])(?P<nums>{_NUM}(?:\s*(?:-|/|to)\s*{_NUM})*)'
    rf'(?:\s?(?P<unit>{_UNIT})(?!\w)|(?P<x>x)(?!\w))')
_AFTER_X = re.compile(rf'\s*[\[(](?P<nums>{_NUM}\s*-\s*{_NUM})')
_TABLE_UNITS = re.compile(rf'(?<![\w])(?:{_UNIT}|vs|speed-?up|x)(?![\w])')
_CELL_NUMBER = re.compile(rf'(?<![\w.]){_NUM}(?![\w.])')
_CODE = re.compile(r'`[^`]*`')
_COMMENT = re.compile(r'<!--.*?-->')


def _begin(line):
    """Return the match of a bench-table marker that is the whole line, or None."""
    return BEGIN.fullmatch(line.strip())


def _end(line):
    return line.strip() == END


class TableError(ValueError):
    """A marker without its end, an unknown kind, a result file that is not there."""


# ----- result files ----------------------------------------------------------------------------
def load(root, path):
    """Return the JSON of the result file ``path`` (relative to ``root``)."""
    full = pathlib.Path(root) / path
    try:
        return json.loads(full.read_text(encoding='utf-8'))
    except FileNotFoundError:
        raise TableError(f'{path}: no such result file (under {root})') from None
    except json.JSONDecodeError as exc:
        raise TableError(f'{path}: not JSON: {exc}') from None


def _section(result, name, path):
    for section in result.get('sections', ()):
        if section.get('name') == name:
            return section
    raise TableError(f'{path}: no {name} section in this result')


def _ms(value):
    """Write a time in ms as the docs do: three significant figures, at most three decimals."""
    if value is None:
        return '-'
    for limit, digits in ((100, 0), (10, 1), (0.1, 2)):
        if abs(value) >= limit:
            return f'{value:.{digits}f}'
    return f'{value:.3f}'


def _times(r):
    return f'{_ms(r["p50_ms"])} / {_ms(r["p99_ms"])}' if r.get('samples') else '-'


def _ratio(entry, key, spread=True):
    found = entry.get('ratios', {}).get(key)
    if not found:
        return ''
    text = f'{found["median"]:.2f}x'
    return text + (f' [{found["spread"][0]:.2f}-{found["spread"][1]:.2f}]' if spread else '')


def _md_table(headers, rows):
    lines = ['| ' + ' | '.join(headers) + ' |', '| ' + ' | '.join('---' for _ in headers) + ' |']
    return lines + ['| ' + ' | '.join(str(c) for c in row) + ' |' for row in rows]


def _without_note(command):
    """Return the command line without its --note (the note follows the source line)."""
    words = shlex.split(command)
    kept = [w for k, w in enumerate(words)
            if w != '--note' and not (k and words[k - 1] == '--note')
            and not w.startswith('--note=')]
    return shlex.join(kept)


def _source(path, result):
    """Return the line under a table: the file, the command, the machine and the date."""
    m, v = result.get('machine', {}), result.get('versions', {})
    run = result.get('run') or {}
    parts = [f'`{path}`']
    if run.get('command'):
        parts.append(f'`{_without_note(run["command"])}`')
    isa = ', '.join(m.get('isa') or ()) or 'no listed ISA extensions'
    if 'cpu' in m:
        parts.append(f'{m["cpu"]} ({isa}), {m.get("usable_cpus")} of {m.get("cpu_count")} '
                     f'CPUs, {result.get("threads")} thread(s)')
        load = [m.get('loadavg_start'), m.get('loadavg_end')]
        if None not in load:
            parts.append(f'load average {load[0][0]:.1f} -> {load[1][0]:.1f}')
    if v:
        parts.append(', '.join(f'{k} {v[k]}' for k in ('onnxruntime', 'torch', 'numpy')
                               if v.get(k)))
    parts.append(result.get('date', '?')[:10])
    text = 'From ' + '; '.join(parts) + '.'
    if run.get('note'):
        text += f' Note: {run["note"]}.'
    return text


# ----- the kinds of table ----------------------------------------------------------------------
def model_table(files):
    """Tabulate the model section: each backend's p50, p99, ratios and compute floor."""
    (path, result), = files
    section = _section(result, 'model', path)
    rows = [[r['name'], _ms(r['p50_ms']), _ms(r['p99_ms']), _ratio(r, 'torch_eager'),
             _ratio(r, 'onnx_fp32'), _ms(r.get('floor_ms')) if 'floor_ms' in r else '',
             f'{r["x_floor"]:.1f}x' if 'x_floor' in r else '']
            for r in section['rows']]
    lines = _md_table(('per frame, batch 1', 'p50 ms', 'p99 ms', 'vs torch [range]',
                       'vs ORT fp32 [range]', 'floor ms', 'p50 / floor'), rows)
    rates, q = section['gemm_rates'], section['int8']
    e = q['action_error_vs_fp32']
    lines += ['', f'FLOPs per frame {section["flops_per_frame"] / 1e9:.3f} G (convolutions '
              f'{section["conv_flops_per_frame"] / 1e9:.3f} G). GEMM rates on the same '
              f'threads: torch fp32 {rates["torch_fp32_gflops"]:.0f} GFLOP/s, ONNX Runtime fp32 '
              f'{rates["onnxruntime_fp32_gflops"]:.0f} GFLOP/s, int8 '
              f'{rates["onnxruntime_int8_gops"]:.0f} GOP/s. int8 against fp32 on {e["frames"]} '
              f'frames ({q["evaluation_source"]}), mean / max abs: steering '
              f'{e["steering"]["mean_abs"]:.4f} / {e["steering"]["max_abs"]:.4f}, throttle '
              f'{e["throttle"]["mean_abs"]:.4f} / {e["throttle"]["max_abs"]:.4f}.',
              '', _source(path, result)]
    return lines


def camera_table(files):
    """Tabulate the camera section: each stream's conversion against the training camera's."""
    (path, result), = files
    section = _section(result, 'camera', path)
    rows = []
    for r in section['rows']:
        name = r['name'].replace(' -> model input', '')
        rows.append([name, _ms(r['p50_ms']), _ms(r['p99_ms']),
                     _ratio(r, 'mono8_640x480', spread=False) or '1x'])
    return _md_table(('frame', 'p50 ms', 'p99 ms', 'vs mono8 640x480'), rows) + [
        '', _source(path, result)]


def _hop(variant, key):
    return next((r for r in variant['rows'] if r['key'] == key), {'samples': 0})


def stack_table(files):
    """Tabulate the stack section: per variant the hops (p50 / p99 ms), the ratio, the drops."""
    (path, result), = files
    section = _section(result, 'stack', path)
    hops = ['camera_to_monet', 'monet_to_command', 'command_to_serial', 'end_to_end']
    if any(_hop(v, 'render').get('samples') for v in section['variants'].values()):
        hops.insert(0, 'render')
    labels = {'render': 'render', 'camera_to_monet': 'camera -> monet',
              'monet_to_command': 'monet -> command', 'command_to_serial': 'command -> serial',
              'end_to_end': 'end to end'}
    by_key = {r['key']: r for r in section['rows']}
    rows = []
    for key, v in section['variants'].items():
        e2e = _hop(v, 'end_to_end')
        rows.append([f'`{key}`', *(_times(_hop(v, h)) for h in hops),
                     _ms(e2e.get('max_ms')), _ms(v.get('target', {}).get('p99_ms_max')),
                     _ratio(by_key.get(f'{key}.end_to_end', {}), 'baseline') or '1',
                     f'{v["dropped"]} of {v["frames"]["published"]}'])
    lines = _md_table(('variant', *(labels[h] for h in hops), 'worst frame',
                       'target p99 <=', 'baseline p50 / p50 [range]', 'dropped by the stack'),
                      rows)
    t = section['target']
    lines += ['', f'Times in ms, p50 / p99 over all frames of {section["title"]}. Target: '
              f'{t["rule"]}: the model p50 here {_ms(section["model_p50_ms"])} ms -> p99 <= '
              f'{_ms(t["p99_ms_max"])} ms.', '', _source(path, result)]
    return lines


def stack_cpu_table(files):
    """Tabulate the stack section's CPU: every node process and the whole machine."""
    (path, result), = files
    section = _section(result, 'stack', path)
    variants = section['variants']
    nodes = list(next(iter(variants.values()))['cpu_cores'])
    rows = []
    for key, v in variants.items():
        cpu = v['cpu_cores']
        busy = v.get('machine_busy_cores')
        load = v.get('loadavg') or [None, None]
        rows.append([f'`{key}`', *(f'{cpu[n]:.2f}' if cpu.get(n) is not None else '?'
                                   for n in nodes),
                     f'{busy:.2f}' if busy is not None else '?',
                     ' -> '.join(f'{x[0]:.1f}' for x in load if x) or '?'])
    return _md_table(('variant (CPU, cores)', *nodes, 'machine busy',
                      'load average'), rows) + ['', _source(path, result)]


def bench_model_table(files):
    """Tabulate ``monet-ros bench-model``: parameters, FLOPs, inference, training step."""
    (path, result), = files
    # Files from before the layout comparison have the contiguous step alone.
    layouts = all('train_step_ms_channels_last' in r for r in result['rows'])
    rows = [[r['variant'], f'{r["parameters"]:,}', f'{r["flops_per_frame"] / 1e9:.3f}',
             _ms(r['infer_ms_per_frame']), f'{r["train_step_ms"]:.0f}',
             *((f'{r["train_step_ms_channels_last"]:.0f}',
                f'{r["channels_last_speedup"]:.2f}x') if layouts else ())]
            for r in result['rows']]
    step = f'training ms/step (batch {result["batch"]})'
    lines = _md_table(('variant', 'parameters', 'GFLOP/frame (224x224)',
                       'inference ms/frame (batch 1)',
                       *((f'{step}, contiguous (NCHW)', f'{step}, channels_last (NHWC)',
                          'channels_last speed-up') if layouts else (step,))), rows)
    return lines + ['', f'From `{path}`: torch {result["torch_version"]}, {result["threads"]} '
                        f'thread(s) on {result["cpu_count"]} CPUs '
                        f'({result.get("cpu") or result["machine"]}), '
                        f'medians of {result["steps"]} calls, {result["date"][:10]}.']


TABLES = {'model': model_table, 'camera': camera_table, 'stack': stack_table,
          'stack-cpu': stack_cpu_table, 'bench-model': bench_model_table}


# ----- rebuilding ------------------------------------------------------------------------------
def _paths(text):
    return [p for p in re.split(r'[\s,]+', text.strip()) if p and p != 'and']


def rebuild(text, root=ROOT, *, where='text'):
    """Return ``text`` with every table between bench-table markers rebuilt from its files."""
    lines = text.split('\n')
    out, k = [], 0
    while k < len(lines):
        line = lines[k]
        out.append(line)
        k += 1
        found = _begin(line)
        if not found:
            if _end(line):
                raise TableError(f'{where}:{k}: {END} without its bench-table marker')
            continue
        end = next((j for j in range(k, len(lines)) if _end(lines[j])), None)
        nested = next((j for j in range(k, end or len(lines)) if _begin(lines[j])), None)
        if end is None or nested is not None:
            raise TableError(f'{where}:{k}: bench-table marker without its {END}')
        kind = found['kind']
        if kind not in TABLES:
            raise TableError(f'{where}:{k}: unknown table kind {kind!r}; kinds are '
                             f'{sorted(TABLES)}')
        files = [(p, load(root, p)) for p in _paths(found['files'])]
        try:
            made = TABLES[kind](files)
        except (KeyError, TypeError, ValueError) as exc:
            if isinstance(exc, TableError):
                raise
            raise TableError(f'{where}:{k}: the {kind} table from {found["files"]}: '
                             f'{type(exc).__name__} {exc}') from None
        out += [''] + made + ['', lines[end]]
        k = end + 1
    return '\n'.join(out)


# ----- figures ---------------------------------------------------------------------------------
def _numbers(value, into):
    """Collect every number of a JSON value, those inside strings too."""
    if isinstance(value, bool) or value is None:
        return into
    if isinstance(value, (int, float)):
        into.append(float(value))
    elif isinstance(value, str):
        into += [float(x) for x in re.findall(_NUM, value)]
    elif isinstance(value, dict):
        for item in value.values():
            _numbers(item, into)
    elif isinstance(value, (list, tuple)):
        for item in value:
            _numbers(item, into)
    return into


def _matches(text_value, unit, numbers):
    """Whether a figure as written (``2.93``) is one of ``numbers`` rounded as in the text."""
    decimals = len(text_value.partition('.')[2])
    value = float(text_value)
    tolerance = 0.5 * 10 ** -decimals + 1e-9
    scales = (1.0, 1e3) if unit in ('us', 'µs') else (1.0,)
    return any(abs(n * s - value) <= tolerance for n in numbers for s in scales)


def figures(text):
    """Return the speed figures of ``text``: [(line, figure as written, [numbers], unit)].

    Also every number of a hand-written table whose header names a unit; none of a
    generated table, of fenced or inline code, or of comments.
    """
    found, fenced, generated, table_units = [], False, False, None
    for n, raw in enumerate(text.split('\n'), 1):
        if raw.lstrip().startswith('```'):
            fenced = not fenced
            continue
        if _begin(raw):
            generated = True
        if _end(raw):
            generated = False
            continue
        if fenced or generated:
            continue
        line = _COMMENT.sub(' ', _CODE.sub(' ', raw))
        if line.lstrip().startswith('|'):
            if table_units is None:     # the header row
                table_units = bool(_TABLE_UNITS.search(line))
            elif table_units and not re.fullmatch(r'[\s|:-]*', line):
                for cell in line.split('|')[2:]:
                    found += [(n, m.group(), [m.group()], 'table')
                              for m in _CELL_NUMBER.finditer(cell)]
                continue
        else:
            table_units = None
        for m in FIGURE.finditer(line):
            unit = m['unit'] or 'x'
            nums = re.findall(_NUM, m['nums'])
            figure = m.group()
            if m['x']:
                after = _AFTER_X.match(line, m.end())
                if after:
                    nums += re.findall(_NUM, after['nums'])
                    figure += line[m.end():after.end()] + ']'
            found.append((n, figure.strip(), nums, unit))
    return found


def _sections(text):
    """Return [(first line, last line, heading)] of the text's sections (heading to heading)."""
    lines = text.split('\n')
    starts = [(0, '')]
    fenced = False
    for k, line in enumerate(lines):
        if line.lstrip().startswith('```'):
            fenced = not fenced
        elif not fenced and re.match(r'#{1,6} ', line):
            starts.append((k, line.lstrip('#').strip()))
    bounds = [s for s, _ in starts[1:]] + [len(lines)]
    return [(s + 1, e, h) for (s, h), e in zip(starts, bounds)]


def _paragraphs(lines):
    """Return [(first line, last line)] of the paragraphs, 1-based.

    A paragraph ends at a blank line; a list item (``- ``, ``1. ``) is a paragraph of its own.
    """
    out, start = [], None
    for k, line in enumerate(lines + [''], 1):
        item = re.match(r'\s*(?:[-*]|\d+\.) ', line)
        if start is not None and (not line.strip() or item):
            out.append((start, k - 1))
            start = None
        if line.strip() and start is None:
            start = k
    return out


def unsourced(text, root=ROOT, *, sections=None, settings=(), where='text'):
    """Return the speed figures of ``text`` with no result file behind them, as messages.

    ``sections``: a pattern of the headings whose sections are read (None: all); paragraphs
    that name ``monet-ros bench`` or a result file are read in every section. ``settings``:
    figures as written that are settings, not measurements. A named file that is not there is
    a message too.
    """
    lines = text.split('\n')
    chosen = set()
    for start, end, heading in _sections(text):
        if sections is None or re.match(sections, heading):
            chosen.update(range(start, end + 1))
    for start, end in _paragraphs(lines):
        block = '\n'.join(lines[start - 1:end])
        if 'monet-ros bench' in block or RESULT_PATH.search(block):
            chosen.update(range(start, end + 1))
    problems, cache = [], {}

    def numbers(path):
        if path not in cache:
            try:
                cache[path] = _numbers(load(root, path), [])
            except TableError as exc:
                problems.append(f'{where}: {exc}')
                cache[path] = []
        return cache[path]

    by_line = {}
    for n, figure, nums, unit in figures(text):
        if n in chosen and figure not in settings:
            by_line.setdefault(n, []).append((figure, nums, unit))
    for start, end, heading in _sections(text):
        block = '\n'.join(lines[start - 1:end])
        files = sorted(set(RESULT_PATH.findall(block)))
        for n in range(start, end + 1):
            for figure, nums, unit in by_line.get(n, ()):
                if not files:
                    problems.append(f'{where}:{n}: {figure!r} has no result file: none is '
                                    f'named in its section ({heading or "the top"})')
                    continue
                missing = [x for x in nums
                           if not any(_matches(x, unit, numbers(p)) for p in files)]
                if missing:
                    problems.append(f'{where}:{n}: {figure!r}: {", ".join(missing)} is in '
                                    f'none of {", ".join(files)}')
    return list(dict.fromkeys(problems))


# ----- command line ----------------------------------------------------------------------------
def add_arguments(parser):
    """Register the bench-tables options."""
    parser.add_argument('files', nargs='*', metavar='FILE.md',
                        help=f'documents (default: {", ".join(DOCUMENTS)}, under --root)')
    parser.add_argument('--root', default=str(ROOT), metavar='DIR',
                        help='the repository root the result paths are relative to '
                             '(default: this checkout)')
    parser.add_argument('--check', action='store_true',
                        help='write nothing; exit 1 when a table is not what its files give or '
                             'a speed figure has no result file')


def check_document(path, root=ROOT):
    """Return the problems of one document: stale tables, figures without a file."""
    root = pathlib.Path(root)
    path = pathlib.Path(path)
    text = path.read_text(encoding='utf-8')
    name = _relative(path, root)
    rules = DOCUMENTS.get(name, {'sections': None, 'settings': {}})
    try:
        made = rebuild(text, root, where=name)
    except TableError as exc:
        return [str(exc)]
    problems = []
    if made != text:
        old, new = text.split('\n'), made.split('\n')
        first = next((k for k, (a, b) in enumerate(zip(old, new)) if a != b),
                     min(len(old), len(new)))
        problems.append(f'{name}:{first + 1}: a generated table is not what its result files '
                        f'give (now {old[first]!r} where the files give {new[first]!r}); '
                        'run monet-ros bench-tables')
    return problems + unsourced(text, root, sections=rules['sections'],
                                settings=rules['settings'], where=name)


def _relative(path, root):
    try:
        return path.resolve().relative_to(root.resolve()).as_posix()
    except ValueError:
        return path.as_posix()


def run(args):
    """Rebuild (or with --check compare) the tables; 0, 1 when --check finds a problem, 2."""
    root = pathlib.Path(args.root)
    paths = [pathlib.Path(f) for f in args.files] or [root / name for name in DOCUMENTS]
    problems = []
    for path in paths:
        if not path.is_file():
            print(f'monet-ros bench-tables: {path}: no such file', file=sys.stderr)
            return 2
        if args.check:
            problems += check_document(path, root)
            continue
        text = path.read_text(encoding='utf-8')
        try:
            made = rebuild(text, root, where=_relative(path, root))
        except TableError as exc:
            print(f'monet-ros bench-tables: {exc}', file=sys.stderr)
            return 2
        if made != text:
            path.write_text(made, encoding='utf-8')
            print(f'rebuilt the tables of {path}')
    for problem in problems:
        print(problem, file=sys.stderr)
    return 1 if problems else 0
