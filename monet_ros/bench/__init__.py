"""``monet-ros bench``: how fast the onboard pieces run on this machine, each beside a baseline.

Every figure is a per-call wall time in ms: its p50 and p99 within each repeat, the median of
those over ``--repeats``, and their spread (min, max) over repeats. Figures that are compared
run interleaved in one process, in blocks of ``--block`` consecutive calls whose order rotates,
so a noisy machine (other jobs on the cores) slows them alike and their ratio holds, while each
call finds its own weights in cache as consecutive frames do; each ratio is the median of the
per-repeat ratios of p50s, with its spread.

Sections (``SECTIONS``, each a function of the settings returning a dict with ``rows``):

- model: the network per frame at batch 1 on prepared inputs (``Policy.run_prepared``): eager
  torch (baseline), ONNX Runtime fp32, the same with I/O binding (preallocated buffers), ONNX
  Runtime int8 (quantised here from the fp32 export with ``model.quantize``), plus the
  preprocessing. Beside them the compute floor: FLOPs per
  frame (torch's flop counter: convolutions and matmuls) over the GEMM throughput measured on
  the same threads; for int8 the convolutions over the int8 GEMM rate (ONNX Runtime
  MatMulInteger, u8 x s8) and the rest over the fp32 one.
- camera: the camera rule (sensors/camera_input.py) per frame, message fields to model input,
  for the D435i's streams (mono8 848x480, rgb8 1280x720, jpeg) beside the training camera's
  own mono8 640x480, which it passes through.
- localisation: ``ScanLocaliser.update`` per 1081-beam scan, default beam subsampling and all
  beams, against the 25 ms scan period (40 Hz).
- topology_map: ``render_topology_map`` per pose along held-out routes, against 25 ms.
- interpreter: the decoder's ``predict_proba`` + entropy per latent decision, against the
  camera period (1/15 s).
- replay: reading + decoding a recorded MCAP bag (camera frames and scans), per message and as
  a multiple of real time.
- stack: the real nodes over DDS on loopback (the sim's camera at ``--stack-rate``, 30 Hz, its
  virtual Arduino driven by the serial bridge, as in ``monet-ros up sim``), ``--stack-duration``
  seconds per variant (``STACK_VARIANTS``: the baseline, each lever alone, the shipped
  defaults). The nodes write per-message timestamps (their ``trace_file``, nodes/trace.py);
  from those come the per-hop latencies (camera publish -> monet receive -> command publish ->
  serial write, and end to end), the frames counted at every node, and from /proc the CPU of
  each process. Beside them the frame read of the monet node, copy against zero-copy view.

The JSON keeps the machine, the library versions, the threads and the settings beside the
sections, as a list; another section adds one entry to ``SECTIONS``.

Where each part lives: ``harness`` (timing, summaries, machine and versions), ``settings``,
``model``, ``per_frame`` (camera, localisation, topology_map, interpreter), ``replay``,
``stack``, ``report`` (the table) and ``cli`` (SECTIONS, ``benchmark``, the command line). The
names below are re-exported from those modules. ``results`` names the files ``--results`` keeps
under the committed ``bench_results/``, and ``tables`` (``monet-ros bench-tables``) builds the
docs' speed tables from them.
"""
from monet_ros.bench.cli import add_arguments, benchmark, run, SECTIONS
from monet_ros.bench.harness import (CAMERA_PERIOD_MS, DEFAULT_OUT, INT8_TARGET_SPEEDUP,
                                     interleaved, machine_info, ratio, row, SCAN_PERIOD_MS,
                                     SCHEMA, summarise, versions, with_budget)
from monet_ros.bench.report import format_table
from monet_ros.bench.settings import BenchSettings
from monet_ros.bench.stack import (read_trace, run_stack, stack_figures, STACK_HOPS,
                                   STACK_STAGES, STACK_VARIANTS, variant_figures)

__all__ = [
    'BenchSettings', 'CAMERA_PERIOD_MS', 'DEFAULT_OUT', 'INT8_TARGET_SPEEDUP', 'SCAN_PERIOD_MS',
    'SCHEMA', 'SECTIONS', 'STACK_HOPS', 'STACK_STAGES', 'STACK_VARIANTS', 'add_arguments',
    'benchmark', 'format_table', 'interleaved', 'machine_info', 'ratio', 'read_trace', 'row',
    'run', 'run_stack', 'stack_figures', 'summarise', 'variant_figures', 'versions',
    'with_budget',
]
