"""Results on file: every speed figure of the docs has a committed result file behind it.

The tables between bench-table markers in README.md and docs/performance.md are exactly what
``monet-ros bench-tables`` builds from their files, every other speed figure there appears in a
result file its section names (monet_ros/bench/tables.py says what counts), and ``monet-ros
bench --results`` keeps its JSON under ``<CPU>_<date>/`` without overwriting a file.
"""
import json
import pathlib
import re

import pytest

from monet_ros import bench, cli
from monet_ros.bench import results, tables

ROOT = pathlib.Path(__file__).resolve().parents[1]
RESULTS = ROOT / results.RESULTS_DIR
MAX_BYTES = 256 * 1024   # KB, not MB: summaries only, no per-frame arrays


@pytest.mark.parametrize('name', sorted(tables.DOCUMENTS))
def test_generated_tables_are_what_their_files_give(name):
    """The --check of bench-tables: each generated table is rebuilt from its files unchanged."""
    text = (ROOT / name).read_text(encoding='utf-8')
    assert tables.BEGIN.search(text), f'{name} has no generated table'
    assert tables.rebuild(text, ROOT, where=name) == text, (
        f'{name}: a table differs from its result files; run monet-ros bench-tables')


@pytest.mark.parametrize('name', sorted(tables.DOCUMENTS))
def test_every_speed_figure_has_a_committed_result_file(name):
    """No speed figure of the document lacks a result file (or lies outside a generated table)."""
    assert tables.check_document(ROOT / name, ROOT) == []


def test_bench_tables_check_passes_on_the_checkout(capsys):
    assert cli.main(['bench-tables', '--check']) == 0, capsys.readouterr().err


def test_result_files_are_small_and_say_where_they_come_from():
    """Each committed result: KB not MB, the machine, versions, threads, settings and date.

    Files written by ``--results`` also carry the run record (command, commit, note) and the
    ISA summary; the folder is named by the file's own CPU model and date.
    """
    files = sorted(RESULTS.glob('*/*.json'))
    assert files
    named = set()
    for name in tables.DOCUMENTS:
        named.update(tables.RESULT_PATH.findall((ROOT / name).read_text(encoding='utf-8')))
    for path in files:
        rel = path.relative_to(ROOT).as_posix()
        assert path.stat().st_size < MAX_BYTES, f'{rel}: {path.stat().st_size} bytes'
        result = json.loads(path.read_text(encoding='utf-8'))
        assert rel in named, f'{rel} is behind no figure of {sorted(tables.DOCUMENTS)}'
        if 'stack' in result and 'offline_evaluation' in result:   # monet-ros demo's report
            assert {'cpu', 'isa', 'cpu_count'} <= set(result['machine'])
            assert {'python', 'numpy', 'torch', 'onnxruntime'} <= set(result['versions'])
            assert 'hops' in result['stack'] and 'date' in result
            continue
        if 'schema' not in result:      # monet-ros bench-model's JSON
            assert {'torch_version', 'threads', 'cpu_count', 'date', 'rows'} <= set(result)
            continue
        assert result['schema'] == bench.SCHEMA
        assert {'cpu', 'isa', 'cpu_count', 'usable_cpus'} <= set(result['machine'])
        assert {'python', 'numpy', 'torch', 'onnxruntime'} <= set(result['versions'])
        assert {'threads', 'settings', 'date', 'sections'} <= set(result)
        folder = f'{results.machine_slug(result["machine"])}_{result["date"][:10]}'
        assert path.parent.name == folder, rel
        if 'run' in result:
            assert result['run']['command'].startswith('monet-ros bench'), rel
            assert {'git_commit', 'name', 'note'} <= set(result['run'])
            assert set(result['machine']['cpu_flags']) == {'avx2', 'avx512', 'vnni', 'amx'}


def test_make_bench_keeps_its_results_on_file():
    makefile = (ROOT / 'Makefile').read_text(encoding='utf-8')
    recipe = makefile.split('\nbench:', 1)[1].split('\n\n', 1)[0]
    assert f'--results {results.RESULTS_DIR}' in recipe


# ----- the rules on a synthetic document -------------------------------------------------------
def _result(p50_ms=2.75, cpu='AMD EPYC', date='2026-12-23T16:00:00+00:00'):
    rows = [{'key': 'mono8_640x480', 'name': 'mono8 640x480 -> model input', 'p50_ms': 0.39,
             'p99_ms': 0.45, 'samples': 10},
            {'key': 'rgb8_1280x720', 'name': 'rgb8 1280x720 -> model input', 'p50_ms': p50_ms,
             'p99_ms': 5.35, 'samples': 10,
             'ratios': {'mono8_640x480': {'median': 0.13, 'spread': [0.12, 0.14]}}}]
    return {'schema': bench.SCHEMA, 'date': date, 'threads': 1, 'settings': {},
            'machine': {'cpu': cpu, 'isa': ['avx2'], 'cpu_count': 2, 'usable_cpus': 2,
                        'loadavg_start': [1.0, 1.0, 1.0], 'loadavg_end': [1.2, 1.0, 1.0]},
            'versions': {'onnxruntime': '1.32.0'},
            'sections': [{'name': 'camera', 'rows': rows}]}


FILE = 'bench_results/AMD-EPYC-avx2_2026-12-23/camera.json'
DOC = f'''# Title

Set-up prose with no figures.

## Speed

<!-- bench-table: camera from {FILE} -->
<!-- /bench-table -->

rgb8 takes 2.75 ms here, 0.13x [0.12-0.14] the training camera's, at a `30 Hz` rate.
'''


@pytest.fixture
def synthetic(tmp_path):
    (tmp_path / FILE).parent.mkdir(parents=True)
    (tmp_path / FILE).write_text(json.dumps(_result()), encoding='utf-8')
    doc = tmp_path / 'doc.md'
    doc.write_text(tables.rebuild(DOC, tmp_path), encoding='utf-8')
    return tmp_path, doc


def test_a_sourced_document_passes(synthetic):
    root, doc = synthetic
    text = doc.read_text(encoding='utf-8')
    assert '| rgb8 1280x720 | 2.75 | 5.35 | 0.13x |' in text
    assert f'From `{FILE}`' in text
    assert tables.check_document(doc, root) == []
    assert cli.main(['bench-tables', '--check', '--root', str(root), str(doc)]) == 0


def test_a_figure_without_a_file_fails(synthetic, capsys):
    """An added figure the named file does not hold, or one in a section naming no file."""
    root, doc = synthetic
    text = doc.read_text(encoding='utf-8')
    doc.write_text(text + '\nThe jpeg stream takes 3.46 ms and 1.46-1.47x longer.\n',
                   encoding='utf-8')
    problems = tables.check_document(doc, root)
    assert len(problems) == 2 and "'3.46 ms'" in problems[0] and "'1.46-1.47x'" in problems[1]
    assert cli.main(['bench-tables', '--check', '--root', str(root), str(doc)]) == 1
    assert '3.46' in capsys.readouterr().err
    # The same figure under a heading that names no file at all.
    doc.write_text(text + '\n## Elsewhere\n\nIt runs at 2.75 ms.\n', encoding='utf-8')
    assert tables.check_document(doc, root) == [
        "doc.md:22: '2.75 ms' has no result file: none is named in its section (Elsewhere)"]
    # A hand-written table with a unit in its header counts its numbers as figures.
    doc.write_text(text + '\n| model | p50 ms |\n| --- | --- |\n| fp32 | 8.77 |\n',
                   encoding='utf-8')
    assert ["'8.77'" in p for p in tables.check_document(doc, root)] == [True]


def test_figures_are_found_as_the_docs_write_them():
    text = ('end to end 10.4 / 20.3 ms, 2.93x [2.27-3.95], 1 x 60 s, 640x480, fp32 2.75 ms, '
            '8 us, 163 GFLOP/s, 30 Hz, from 14.3 to 2.5 ms, `7.1 ms` <!-- 9 ms -->')
    found = [(figure, nums) for _, figure, nums, _ in tables.figures(text)]
    assert found == [('10.4 / 20.3 ms', ['10.4', '20.3']),
                     ('2.93x [2.27-3.95]', ['2.93', '2.27', '3.95']),
                     ('2.75 ms', ['2.75']), ('8 us', ['8']), ('163 GFLOP/s', ['163']),
                     ('30 Hz', ['30']), ('14.3 to 2.5 ms', ['14.3', '2.5'])]
    assert tables._matches('8', 'us', [0.0081]) and not tables._matches('8', 'ms', [0.0081])
    assert tables._matches('2.93', 'x', [2.9349]) and not tables._matches('2.93', 'x', [2.936])


def test_a_table_edited_by_hand_or_from_a_changed_file_fails(synthetic):
    root, doc = synthetic
    text = doc.read_text(encoding='utf-8')
    doc.write_text(text.replace('| 2.75 |', '| 2.70 |'), encoding='utf-8')
    assert 'not what its result files give' in tables.check_document(doc, root)[0]
    doc.write_text(text, encoding='utf-8')
    (root / FILE).write_text(json.dumps(_result(p50_ms=3.1)), encoding='utf-8')
    assert any('not what its result files give' in p for p in tables.check_document(doc, root))
    assert cli.main(['bench-tables', '--root', str(root), str(doc)]) == 0
    assert '| rgb8 1280x720 | 3.10 | 5.35 | 0.13x |' in doc.read_text(encoding='utf-8')


@pytest.mark.parametrize('bad, message', [
    ('<!-- bench-table: camera from FILE -->\n', 'without its'),
    ('<!-- /bench-table -->\n', 'without its bench-table marker'),
    ('<!-- bench-table: warp from FILE -->\n<!-- /bench-table -->\n', 'unknown table kind'),
    ('<!-- bench-table: camera from bench_results/x/none.json -->\n<!-- /bench-table -->\n',
     'no such result file'),
])
def test_broken_markers_are_named(synthetic, bad, message):
    root, _ = synthetic
    with pytest.raises(tables.TableError, match=message):
        tables.rebuild(bad.replace('FILE', FILE), root)


# ----- the results folder ----------------------------------------------------------------------
def test_cpu_slug_names_the_folder_as_committed():
    assert results.cpu_slug('AMD EPYC') == 'AMD-EPYC'
    assert (results.cpu_slug('Intel(R) Xeon(R) Platinum 8481C CPU @ 2.70GHz')
            == 'Intel-Xeon-Platinum-8481C')
    assert results.cpu_slug('AMD EPYC 7763 64-Core Processor') == 'AMD-EPYC-7763-64-Core'
    assert results.cpu_slug('') == 'unknown-cpu'
    assert all(re.fullmatch(r'[A-Za-z0-9-]+_\d{4}-\d{2}-\d{2}', p.name)
               for p in RESULTS.iterdir() if p.is_dir())


def test_the_folder_names_the_isa_tier():
    """Two machines that both call themselves AMD EPYC get two folders."""
    assert results.machine_slug({'cpu': 'AMD EPYC', 'isa': ['avx2', 'fma']}) == 'AMD-EPYC-avx2'
    assert results.machine_slug({'cpu': 'AMD EPYC', 'isa': [
        'avx2', 'avx512f', 'avx512_bf16', 'avx512_vnni']}) == 'AMD-EPYC-avx512'
    assert results.machine_slug({'cpu': 'Intel Xeon', 'isa': ['avx512f', 'amx_tile']}) == (
        'Intel-Xeon-amx')
    assert results.machine_slug({'cpu': 'Cortex-A78AE', 'isa': ['asimd']}) == 'Cortex-A78AE'
    result = {'machine': {'cpu': 'AMD EPYC', 'isa': ['avx2']}, 'date': '2026-12-24T16:00:00'}
    assert results.result_path('r', result, 'stack').as_posix() == (
        'r/AMD-EPYC-avx2_2026-12-24/stack.json')


def test_cpu_flags_summarise_the_isa():
    assert results.cpu_flags(['avx2', 'fma']) == {
        'avx2': True, 'avx512': False, 'vnni': False, 'amx': False}
    assert results.cpu_flags(['avx512f', 'avx512_vnni', 'amx_int8']) == {
        'avx2': False, 'avx512': True, 'vnni': True, 'amx': True}


def test_a_second_run_gets_a_distinct_name(tmp_path):
    path = tmp_path / 'AMD-EPYC-avx2_2026-12-23' / 'model.json'
    assert results.write_new(path, {'a': 1}) == path
    second = results.write_new(path, {'a': 2})
    assert second.name == 'model-2.json' and results.write_new(path, {}).name == 'model-3.json'
    assert json.loads(path.read_text(encoding='utf-8')) == {'a': 1}
    assert results.run_name(('model', 'stack')) == 'model+stack'
    assert results.run_name(()) == 'bench' and results.run_name((), 'idle') == 'idle'
    with pytest.raises(ValueError, match='--name'):
        results.run_name((), '../x')


def test_git_commit_is_read_without_git(tmp_path):
    sha = 'a' * 40
    git = tmp_path / 'repo' / '.git'
    (git / 'refs' / 'heads').mkdir(parents=True)
    (git / 'HEAD').write_text('ref: refs/heads/main\n', encoding='utf-8')
    (git / 'refs' / 'heads' / 'main').write_text(sha + '\n', encoding='utf-8')
    inner = tmp_path / 'repo' / 'pkg' / 'sub'
    inner.mkdir(parents=True)
    assert results.git_commit(inner) == sha
    (git / 'refs' / 'heads' / 'main').unlink()
    (git / 'packed-refs').write_text(f'# pack-refs\n{"b" * 40} refs/heads/main\n',
                                     encoding='utf-8')
    assert results.git_commit(inner) == 'b' * 40
    assert results.git_commit(tmp_path / 'elsewhere') in (None, results.git_commit())


def test_bench_results_option_keeps_the_run_on_file(tmp_path, monkeypatch, capsys):
    """--results writes <CPU>_<date>/<name>.json with the run record; --out is then optional."""
    def other_section(settings):
        runs = bench.interleaved({'a': lambda i: None}, settings)
        return {'title': 'stand-in', 'rows': [bench.row('a', 'a', runs['a'])]}
    monkeypatch.setattr(bench.cli, 'SECTIONS', bench.SECTIONS + (('other', other_section),))
    args = ['bench', '--sections', 'other', '--repeats', '1', '--frames', '2',
            '--results', str(tmp_path), '--note', 'shared machine']
    assert cli.main(args) == 0
    assert cli.main(args) == 0
    written = sorted(tmp_path.glob('*/*.json'))
    assert [p.name for p in written] == ['other-2.json', 'other.json']
    result = json.loads(written[1].read_text(encoding='utf-8'))
    assert written[1].parent.name == (f'{results.machine_slug(result["machine"])}_'
                                      f'{result["date"][:10]}')
    assert result['run']['command'] == 'monet-ros ' + ' '.join(args[:-1]) + " 'shared machine'"
    assert result['run']['note'] == 'shared machine' and result['run']['name'] == 'other'
    assert set(result['machine']['cpu_flags']) == {'avx2', 'avx512', 'vnni', 'amx'}
    assert 'wrote out/bench' not in capsys.readouterr().out
