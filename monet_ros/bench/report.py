"""The bench result as a table, with the notes that say what each figure is beside."""
import os


from monet_ros.bench.stack import STACK_STAGES


def _ratio_text(entry):
    return '; '.join(f'{r["median"]:.2f}x vs {key} [{r["spread"][0]:.2f}-{r["spread"][1]:.2f}]'
                     for key, r in entry.get('ratios', {}).items())


def _reference_text(entry):
    if 'target_ms' in entry:
        met = entry.get('samples') and entry['p99_ms'] <= entry['target_ms']
        return f'target p99 <= {entry["target_ms"]:.2f} ms: {"met" if met else "NOT met"}'
    if 'floor_ms' in entry:
        return f'floor {entry["floor_ms"]:.3f} ms ({entry["x_floor"]:.1f}x floor)'
    if 'budget_ms' in entry:
        return f'budget {entry["budget_ms"]:.1f} ms ({entry["headroom"]:.0f}x headroom)'
    if 'realtime_factor' in entry:
        return f'{entry["realtime_factor"]:.1f}x real time, {entry["mib_per_s"]:.0f} MiB/s'
    if 'per_decision_ms' in entry:
        return f'{entry["per_decision_ms"] * 1e3:.1f} us per decision'
    return ''


def format_table(result):
    """Return the result as text: one block per section, one line per figure."""
    m, v = result['machine'], result['versions']
    lines = [f'{m["cpu"]} ({m["arch"]}, {m["usable_cpus"]} of {m["cpu_count"]} CPUs usable, '
             f'{", ".join(m["isa"]) or "no listed ISA extensions"}); load average '
             f'{_load(m["loadavg_start"])} -> {_load(m.get("loadavg_end"))}',
             f'python {v["python"]}, torch {v["torch"]}, onnxruntime {v["onnxruntime"]}, '
             f'numpy {v["numpy"]}; {result["threads"]} thread(s); '
             f'{result["settings"]["repeats"]} repeats x {result["settings"]["frames"]} calls, '
             f'interleaved in blocks of {result["settings"]["block"]}']
    headers = ('figure', 'p50 ms', 'p99 ms', 'p50 range', 'baseline p50 / p50 [range]',
               'reference')
    for section in result['sections']:
        rows = section['rows']
        table = [[r['name'], f'{r["p50_ms"]:.3f}', f'{r["p99_ms"]:.3f}',
                  f'{r["p50_spread_ms"][0]:.3f}-{r["p50_spread_ms"][1]:.3f}',
                  _ratio_text(r), _reference_text(r)] if r.get('samples') else
                 [r['name'], '-', '-', '-', '', 'no frame made it'] for r in rows]
        widths = [max(len(h), *(len(t[i]) for t in table)) for i, h in enumerate(headers)]
        lines += ['', section['title'],
                  '  '.join(h.ljust(w) for h, w in zip(headers, widths)).rstrip(),
                  '  '.join('-' * w for w in widths)]
        lines += ['  '.join(c.ljust(w) for c, w in zip(t, widths)).rstrip() for t in table]
        if section['name'] == 'model':
            lines += _model_notes(section)
        if section['name'] == 'stack':
            lines += _stack_notes(section)
    lines.append(f'\n{result["wall_s"]:.0f} s, {result["date"]}')
    return '\n'.join(lines)


def _load(values):
    return '?' if not values else '/'.join(f'{x:.2f}' for x in values)


def _model_notes(section):
    q, rates = section['int8'], section['gemm_rates']
    e = q['action_error_vs_fp32']
    verdict = 'met' if q['target_met'] else 'NOT met'
    return [
        f'FLOPs/frame {section["flops_per_frame"] / 1e9:.3f} G (convolutions '
        f'{section["conv_flops_per_frame"] / 1e9:.3f} G); GEMM rates: torch fp32 '
        f'{rates["torch_fp32_gflops"]:.0f} GFLOP/s, ORT fp32 '
        f'{rates["onnxruntime_fp32_gflops"]:.0f} GFLOP/s, ORT int8 '
        f'{rates["onnxruntime_int8_gops"]:.0f} GOP/s',
        f'int8 vs fp32 ONNX: {q["speedup_vs_onnx_fp32"]:.2f}x (target '
        f'{q["target_speedup"]:g}x: {verdict}); action error on {e["frames"]} frames '
        f'({q["evaluation_source"]}): steering mean {e["steering"]["mean_abs"]:.4f} max '
        f'{e["steering"]["max_abs"]:.4f}, throttle mean {e["throttle"]["mean_abs"]:.4f} max '
        f'{e["throttle"]["max_abs"]:.4f}',
        f'calibration: {q["quantization"]["calibration_source"]}',
    ] + (_auto_notes(section['auto']) if 'auto' in section else [])


def _auto_notes(auto):
    """Return what backend auto picked and each candidate's figures (model/backend_choice.py)."""
    lines = [f'backend auto: {auto["chosen"]} ({auto["kind"]}), the fastest p50 within '
             f'{auto["tolerance"]:g} of fp32; {auto["calls"]} calls each after '
             f'{auto["warmup"]} warm-up, {auto["threads"]} thread(s), load '
             f'{_load(auto["loadavg"])}; {auto["cache"]["status"]}']
    for c in auto['candidates']:
        figures = (f'p50 {c["p50_ms"]:.3f} ms, p99 {c["p99_ms"]:.3f} ms'
                   if c['p50_ms'] is not None else 'not timed')
        error = '' if c['action_error'] is None else f', action error {c["action_error"]:.4f}'
        lines.append(f'    {c["kind"]} {c["file"]}: {figures}{error}; {c["reason"]}')
    return lines


def _scheduling_text(runs):
    """Return 'monet SCHED_FIFO 10 x14, ...' for the nodes not all on SCHED_OTHER (first run)."""
    first = next((r for r in runs or () if r), None)
    if not first:
        return ''
    return ', '.join(f'{node} ' + ' + '.join(f'{policy} x{n}' for policy, n in kinds.items())
                     for node, kinds in first.items() if set(kinds) - {'SCHED_OTHER'})


def _stack_notes(section):
    """Frame counts at every node, CPU per process and the verdicts, one block per variant."""
    lines = [f'target: {section["target"]["rule"]}: model p50 {section["model_p50_ms"]:.2f} ms '
             f'-> p99 <= {section["target"]["p99_ms_max"]:.2f} ms']
    for key, v in section['variants'].items():
        f, lost, ref = v['frames'], v['lost'], v['monet_refusals']
        counts = ' -> '.join(f'{k} {f[k]}' + (f' (-{lost[k]})' if lost.get(k) else '')
                             for k, _, _ in STACK_STAGES)
        why = ', '.join(f'{k} {n}' for k, n in ref.items() if n) or 'none'
        cpu = ', '.join(f'{n} {c:.2f}' if c is not None else f'{n} ?'
                        for n, c in v['cpu_cores'].items())
        busy = v['machine_busy_cores']
        t = v['target']
        lines += [
            f'{key}: {v["label"]}',
            f'    frames in {v["window_s"]:.0f} s: {counts}; dropped by the stack '
            f'{v["dropped"]}' + (f' (sim did not render {v["not_rendered"]})'
                                 if v['not_rendered'] else '') + f'; monet refused: {why}'
            + (f'; {v["foreign"]} foreign stamps (another stack on domain ids '
               f'{v["domain_ids"]}?)' if v['foreign'] else ''),
            f'    CPU (cores): {cpu}; machine busy {busy:.2f} of {os.cpu_count()} cores, load '
            f'{_load(v["loadavg"][0])} -> {_load(v["loadavg"][1])}' if busy is not None else
            f'    CPU (cores): {cpu}',
            f'    target: p99 {"met" if t["latency_met"] else "NOT met"}, no drop '
            f'{"met" if t["no_drop_met"] else "NOT met"}']
        scheduling = _scheduling_text(v.get('scheduling'))
        if scheduling:
            lines.append(f'    scheduling: {scheduling}')
    if section.get('verdicts'):
        lines += ['per run (hops p50/p99 ms; the model p50 timed before and after it):']
        lines += [f'  {line}' for line in section['verdicts']]
    return lines
