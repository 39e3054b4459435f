"""The ``humanoid-estimator`` command: one entry point, one subcommand per tool.

Each subcommand lives in its own module exposing ``add_arguments(parser)`` and
``run(args) -> int``; modules are imported only when their subcommand runs, so the replay
harness works without rclpy and the node's tools without matplotlib.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from humanoid_estimator.core.errors import EstimatorError

SUBCOMMANDS = {
    'replay': ('humanoid_estimator.replay.cli',
               'estimate the base from a bag and score it against ground truth'),
    'observability': ('humanoid_estimator.replay.observability_cli',
                      'rank analysis of the linearised dynamics EKF'),
    'play': ('humanoid_estimator.ros.player', "publish a bag's topics (like ros2 bag play)"),
    'record': ('humanoid_estimator.ros.recorder', 'record live topics to an MCAP bag'),
    'batch': ('humanoid_estimator.replay.batch',
              'replay many bags (or a parameter sweep) in parallel processes or on Ray'),
    'config': ('humanoid_estimator.config_cli',
               'print a commented config template, or check a config against its URDF'),
    'bench': ('humanoid_estimator.bench', 'per-tick time, replay speed and breakdown'),
}


def main(argv: list[str] | None = None) -> int:
    """Run the command line; return the exit status."""
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(prog='humanoid-estimator', description=__doc__.split('\n')[0])
    sub = parser.add_subparsers(dest='command', required=True, metavar='COMMAND')
    if argv and argv[0] in SUBCOMMANDS:
        # Build only the parser of the chosen subcommand (imports its module).
        name = argv[0]
        module_name, help_text = SUBCOMMANDS[name]
        module = importlib.import_module(module_name)
        module.add_arguments(sub.add_parser(name, help=help_text, description=help_text))
        args = parser.parse_args(argv)
        try:
            return int(module.run(args) or 0)
        except EstimatorError as err:
            print(f'humanoid-estimator {name}: error: {err}', file=sys.stderr)
            return 2
        except KeyboardInterrupt:
            return 130
    for name, (_, help_text) in SUBCOMMANDS.items():
        sub.add_parser(name, help=help_text, add_help=False)
    parser.parse_args(argv)
    return 2


if __name__ == '__main__':
    sys.exit(main())
