"""``python -m walkassist_ros.can serve|frames|load``: remote server (127.0.0.1) and tables."""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence

from walkassist_ros.can.bus import serve
from walkassist_ros.can.errors import CanLayerError
from walkassist_ros.can.load import bus_load, load_table
from walkassist_ros.can.protocol import Protocol


def frames_table(p: Protocol) -> str:
    """Every frame and signal of the database as a Markdown table."""
    rows = ['| frame | id | DLC | cycle [ms] | sender | signal | bits | type | scale | range | unit |',
            '|---|---|---|---|---|---|---|---|---|---|---|']
    for spec in p.frames:
        m = spec.message
        first = True
        for sig in sorted(m.signals, key=lambda s: s.start):
            kind = ('float' if sig.is_float else 'int' if sig.is_signed else 'uint')
            lo, hi = spec.ranges.get(sig.name, (sig.minimum, sig.maximum))
            head = (f'| {spec.name} | 0x{spec.frame_id:03X} | {spec.length} | '
                    f'{round(spec.cycle_time * 1000) if spec.cycle_time else "-"} | {", ".join(m.senders)} ')
            rows.append((head if first else '| | | | | ')
                        + f'| {sig.name} | {sig.start}..{sig.start + sig.length - 1} | {kind}{sig.length} '
                        f'| {sig.scale:g} | [{lo:.10g}, {hi:.10g}] | {sig.unit or ""} |')
            first = False
    return '\n'.join(rows)


def main(argv: Sequence[str] | None = None) -> int:
    """Run one sub-command."""
    ap = argparse.ArgumentParser(prog='python -m walkassist_ros.can', description=__doc__)
    sub = ap.add_subparsers(dest='cmd', required=True)
    s = sub.add_parser('serve', help='serve a CAN bus over python-can-remote on loopback; prints "serving URL"')
    s.add_argument('--host', default='127.0.0.1', help='loopback address to bind (default 127.0.0.1)')
    s.add_argument('--port', type=int, default=0, help='TCP port (default 0: a free one, printed)')
    s.add_argument('--interface', default='virtual', choices=('virtual', 'socketcan'))
    s.add_argument('--channel', default='walker')
    s.add_argument('--bitrate', type=int, default=None)
    fr = sub.add_parser('frames', help='the frames and signals of the DBC (Markdown table)')
    fr.add_argument('--dbc', default=None)
    ld = sub.add_parser('load', help='bus load at the DBC frame rates (Markdown table)')
    ld.add_argument('--dbc', default=None)
    ld.add_argument('--bitrate', type=int, default=None)
    args = ap.parse_args(argv)
    try:
        if args.cmd == 'serve':
            logging.basicConfig(level=logging.WARNING, format='%(asctime)s %(name)s %(message)s')
            serve(args.host, args.port, args.interface, args.channel, args.bitrate,
                  ready=lambda url: print(f'serving {url}', flush=True))
        elif args.cmd == 'frames':
            print(frames_table(Protocol.load(args.dbc)))
        else:
            print(load_table(bus_load(Protocol.load(args.dbc), args.bitrate)))
    except CanLayerError as exc:
        print(f'error: {exc}', file=sys.stderr if args.cmd != 'serve' else sys.stdout, flush=True)
        return 2
    return 0


if __name__ == '__main__':
    sys.exit(main())
