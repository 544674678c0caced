"""The odometry's figures through the node graph: the S-shaped route over sensor-noise seeds, as a table.

Usage (from the repository, the package on PYTHONPATH, a ROS_DOMAIN_ID of its own)::

    python scripts/odometry_bench.py [--seeds 10] [--hardware can] [--real-time] [--json]
                                     [--encoder-counts 4096] [--force-noise 0.25] [--accel-noise 0.05]

Each seed is one walk of the S-shaped route with the mock's sensor noise seeded by it
(``sensors.seed``): 4096-count encoders, 25 % force noise and 0.05 m/s^2 accelerometer noise by
default, through the CAN driver and sensor nodes on a virtual bus (``--hardware topics``: the
topic-level mock). Per seed: whether the goal was reached, the true distance from the goal at the
planned arrival [m] and the true heading error [rad], and the odometry's error against the true
pose [m, rad] there. Not a test (no timing, several minutes for 10 CAN runs on simulated time,
about 35 s of wall time each with ``--real-time``); issue 16's "Done when" asks for every seed
within 0.02 m of the goal.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

from rclpy.parameter import Parameter

from walkassist_ros.session.graph import run_graph


def run_seed(seed: int, args: argparse.Namespace) -> dict[str, float | bool | int]:
    """One walk with the noise of ``seed``: its figures (m, rad, s)."""
    overrides = [Parameter('sensors.encoder_counts', value=int(args.encoder_counts)),
                 Parameter('sensors.force_noise', value=float(args.force_noise)),
                 Parameter('sensors.accel_noise', value=float(args.accel_noise)),
                 Parameter('sensors.seed', value=int(seed))]
    t0 = time.perf_counter()
    r = run_graph('s_shape', executor='events', timeout=float(args.timeout), real_time=bool(args.real_time),
                  hardware=args.hardware, mock_overrides=overrides)
    e, o = r.final_error, r.odom_error
    return {'seed': seed, 'goal_reached': r.goal_reached, 'goal_distance': math.hypot(e['x'], e['y']),
            'goal_heading': abs(e['theta']), 'odom_error': math.hypot(o.get('x', math.nan), o.get('y', math.nan)),
            'odom_heading': abs(o.get('theta', math.nan)), 'duration': r.duration,
            'wall': time.perf_counter() - t0}


def main(argv: list[str] | None = None) -> int:
    """Run the seeds, print the table (or JSON); exit 1 if a seed ends beyond --bound of the goal."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--seeds', type=int, default=10)
    ap.add_argument('--first-seed', type=int, default=0)
    ap.add_argument('--hardware', choices=('can', 'topics'), default='can')
    ap.add_argument('--real-time', action='store_true', help='wall-clock pace (default: simulated time)')
    ap.add_argument('--encoder-counts', type=int, default=4096)
    ap.add_argument('--force-noise', type=float, default=0.25)
    ap.add_argument('--accel-noise', type=float, default=0.05)
    ap.add_argument('--timeout', type=float, default=300.0, help='wall-clock limit per run, s')
    ap.add_argument('--bound', type=float, default=0.02, help='goal distance every seed must stay within, m')
    ap.add_argument('--json', action='store_true')
    args = ap.parse_args(argv)
    rows = [run_seed(s, args) for s in range(args.first_seed, args.first_seed + args.seeds)]
    worst = max(float(r['goal_distance']) for r in rows)
    ok = all(r['goal_reached'] for r in rows) and worst <= args.bound
    if args.json:
        print(json.dumps({'hardware': args.hardware, 'real_time': args.real_time, 'rows': rows,
                          'worst_goal_distance': worst, 'within_bound': ok}, indent=1))
    else:
        print(f'S-shaped route, {args.hardware} path, {"wall-clock" if args.real_time else "simulated"} time, '
              f'{args.encoder_counts} counts, {args.force_noise:.0%} force noise, {args.accel_noise} m/s^2 accel noise')
        print(f'{"seed":>4}  {"reached":>7}  {"goal dist m":>11}  {"goal head rad":>13}  {"odom err m":>10}  '
              f'{"odom head rad":>13}  {"wall s":>6}')
        for r in rows:
            print(f'{r["seed"]:>4}  {r["goal_reached"]!s:>7}  {r["goal_distance"]:>11.4f}  {r["goal_heading"]:>13.4f}  '
                  f'{r["odom_error"]:>10.5f}  {r["odom_heading"]:>13.5f}  {r["wall"]:>6.1f}')
        print(f'worst goal distance {worst:.4f} m: {"within" if ok else "NOT within"} {args.bound} m')
    return 0 if ok else 1


if __name__ == '__main__':
    sys.exit(main())
