"""The ``monet-ros`` command: one subcommand per job (train, collect, export-onnx, ...).

Each subcommand lives beside the code it drives and is imported only when it is run, so
``monet-ros --help`` stays fast and a subcommand's heavy imports (torch, sklearn) cost nothing
to the others.
"""
import argparse
import importlib
import sys

# name -> (module, help). The module defines ``add_arguments(parser)`` and ``run(args) -> int``.
SUBCOMMANDS = {
    'bench-model': ('monet_ros.model.profile',
                    'Benchmark the MoNet variants: parameters, FLOPs, latency'),
    'bench': ('monet_ros.bench.cli',
              'Time the onboard pieces (model backends incl. int8, localisation, map, decoder, '
              'replay) beside their baselines; table + JSON'),
    'bench-tables': ('monet_ros.bench.tables',
                     'Rebuild the speed tables in README.md and docs/performance.md from the '
                     'result files under bench_results/; --check compares instead'),
    'fit-decoder': ('monet_ros.interpret.cli_fit_decoder',
                    'Fit the latent-decision -> task-probability decoder (SVM + Platt) to JSON'),
    'train': ('monet_ros.training.cli_train',
              'Train a network (MoNet or a variant) on synthetic data or dataset shards'),
    'export-onnx': ('monet_ros.training.cli_export',
                    'Export a checkpoint to ONNX and check it against torch; --int8 also '
                    'quantises it (static, calibrated on dataset frames)'),
    'collect': ('monet_ros.sim.cli_collect',
                'Drive the expert in the simulator and record a rosbag2 (sim time)'),
    'build-dataset': ('monet_ros.training.cli_build_dataset',
                      'Turn rosbag2 recordings into training shards (matched, time-block split)'),
    'evaluate': ('monet_ros.sim.evaluate',
                 'Closed-loop success rate per task (ST/SI/LT/RT/CA) on scripted scenarios'),
    'promote': ('monet_ros.study.promote',
                'Gate a candidate model: held-out closed loop against the shipped one, task by '
                'task; refused (exit 1) if it loses on any; --install DIR copies it if it passes'),
    'up': ('monet_ros.bringup.up', 'Start the stack (robot, sim, replay BAG): a process per node'),
    'extract-features': ('monet_ros.interpret.features',
                         'Latent features of a checkpoint over a dataset split, with RSM scores'),
    'demo': ('monet_ros.demo', 'The main job: collect, evaluate, run the ROS stack closed loop'),
    'study': ('monet_ros.study.cli',
              'Train and judge MoNet, ViTNet, MUL, Iden and NoLGC alike; write the report'),
    'write-config': ('monet_ros.nodes.config_files',
                     "Write config/<node>.yaml from the nodes' parameter dataclasses"),
    'export-map': ('monet_ros.sim.cli_export_map',
                   'Write a simulator world as a nav2 map_server map and a nav2_route graph'),
    'recover-bag': ('monet_ros.bags.cli_recover',
                    'Rewrite a bag whose recorder was killed (SIGKILL, crash, power loss) as a '
                    'closed bag beside it'),
    'snapshots': ('monet_ros.bags.cli_snapshots',
                  "List the flight recorder's snapshots in a folder: when, why, how long"),
    'flight-record': ('monet_ros.bags.cli_flight_record',
                      'Run a recorded bag through the flight recorder offline: the snapshots it '
                      'would have kept, and their share of the bytes and camera frames'),
}


def build_parser():
    """Return the top-level parser with every subcommand registered."""
    parser = argparse.ArgumentParser(prog='monet-ros', description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest='command', metavar='COMMAND')
    for name, (module_name, help_text) in SUBCOMMANDS.items():
        sp = sub.add_parser(name, help=help_text, description=help_text)
        sp.set_defaults(_module=module_name)
        # Argument definitions are cheap; the module's heavy imports happen inside run().
        importlib.import_module(module_name).add_arguments(sp)
    return parser


def main(argv=None):
    """Parse ``argv`` and run the chosen subcommand; return its exit status."""
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(argv)
    args._argv = argv    # the exact command line, for what a run records (bench results)
    if not getattr(args, 'command', None):
        parser.print_help()
        return 2
    module = importlib.import_module(args._module)
    try:
        return int(module.run(args) or 0)
    except KeyboardInterrupt:
        return 130


if __name__ == '__main__':
    sys.exit(main())
