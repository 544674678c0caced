"""``walkassist bench``: the benchmark sections of walkassist_ros/bench/, as JSON."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from walkassist_ros.cli.args import REPEAT, CliError
from walkassist_ros.cli.inputs import PARAMS_HELP, Adder, config_of
from walkassist_ros.cli.output import json_default

__all__ = ['add_parsers', 'cmd_bench']


def cmd_bench(args: argparse.Namespace) -> int:
    """Run the benchmarks (walkassist_ros/bench/) and print JSON."""
    from walkassist_ros.bench import SECTIONS, run_bench
    from walkassist_ros.bench.targets import targets_table

    sections = args.only.split(',') if args.only else list(SECTIONS)
    unknown = [s for s in sections if s not in SECTIONS]
    if unknown:
        raise CliError(f'--only: unknown bench section(s) {", ".join(unknown)}; choose from {", ".join(SECTIONS)}')
    out = run_bench(config_of(args), sections, args.repeat)
    print(json.dumps(out, indent=2, default=json_default))
    if args.table:
        print(targets_table(out), file=sys.stderr)
    return 1 if any(isinstance(v, dict) and 'error' in v for v in out.values()) else 0


def add_parsers(add: Adder) -> None:
    """Add ``bench`` through the CLI's ``add(name, **kwargs)``."""
    bench = add('bench', help='benchmark the guidance step and closed-loop runs (JSON)')
    bench.add_argument('--params', type=Path, default=None, help=PARAMS_HELP)
    bench.add_argument('--repeat', type=REPEAT, default=3, help='closed-loop runs per scenario')
    bench.add_argument('--only', default='', metavar='SECTIONS',
                       help='comma-separated: guidance, echo, latency, graph, can, cia402, can_latency, graph_can, '
                            'bag, recorder, reader, replay, fleet (default: all); latency and can_latency run echo '
                            'first, for their ratios to its p99')
    bench.add_argument('--table', action='store_true',
                       help="also print issue 13's speed targets with this run's figures (Markdown, on stderr)")
    bench.set_defaults(func=cmd_bench, mode=None)
