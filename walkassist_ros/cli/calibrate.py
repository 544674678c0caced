"""The ``walkassist calibrate`` command: its options and its three uses (session/calibrate.py does the work).

- ``walkassist calibrate BAG... -o FILE``: estimate the wheel radius and half track from
  sessions with a ground-truth track (``--truth-topic``, default ground_truth) or, with one
  ``--start-pose`` and ``--end-pose`` per bag, from the poses measured on the floor; print
  the estimate and write the parameter file.
- ``walkassist calibrate --simulate BAG``: record a simulated calibration session (a
  straight run and turns on the spot, sim/calibration_session.py) walked by a plant whose
  wheels are ``--wheel-radius-scale`` and ``--half-track-scale`` times the model's.
- ``walkassist calibrate --routes``: walk the hold-out routes (the S-shaped, the turn-around
  and five random goals) in the simulator with odometry, the controller's model from
  ``--params`` (a calibrated file), the plant ``--plant-params`` (default: the package's
  parameters) scaled likewise; exit 1 if a route ends beyond ``--tolerance`` of its goal.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
from pathlib import Path
from typing import Any

from walkassist_ros.cli.args import SEED, CliError, check_parent, number_type, pose_type, topic_type
from walkassist_ros.control.calibration import calibrate
from walkassist_ros.session.calibrate import (
    bag_equations,
    check_routes,
    odometry_sensors,
    pose_bag_equations,
    write_parameter_file,
    write_session,
)
from walkassist_ros.session.paramfiles import load_config
from walkassist_ros.sim.calibration_session import CalibrationRoute, simulate_session

__all__ = ['add_parser', 'cmd_calibrate']


def _pair(text: str) -> tuple[float, float]:
    """An argparse type: ``M,RAD``, two finite numbers >= 0 (a distance [m] and an angle [rad])."""
    try:
        values = [float(p) for p in text.split(',')]
    except ValueError:
        values = []
    if len(values) != 2 or not all(math.isfinite(v) and 0.0 <= v <= 1.0 for v in values):
        msg = f'a measurement standard deviation must be M,RAD (two numbers in [0, 1]: m, rad), got {text!r}'
        raise argparse.ArgumentTypeError(msg)
    return values[0], values[1]


def add_parser(add: Any) -> argparse.ArgumentParser:
    """Add the ``calibrate`` sub-command through the CLI's ``add(name, **kwargs)``."""
    scale = number_type('a scale factor', 0.5, 2.0)
    cal = add('calibrate', help='wheel radius and half track from sessions with known ground truth -> parameter file')
    cal.add_argument('bags', nargs='*', type=Path, metavar='BAG',
                     help='session bags (wheel_states with positions, and a ground truth or measured end poses)')
    cal.add_argument('-o', '--out', type=Path, default=None, metavar='YAML',
                     help='write the calibrated parameter file here (the --params values, r and b replaced)')
    cal.add_argument('--params', type=Path, default=None,
                     help="the model's parameter file (default: config/walkassist.yaml): its r and b are the "
                          'starting point and sanity check, its values go into --out; with --routes: the '
                          "controller's model")
    cal.add_argument('--truth-topic', type=topic_type, default='ground_truth', metavar='TOPIC',
                     help='ground-truth topic: nav_msgs/Odometry, geometry_msgs/PoseStamped or '
                          'PoseWithCovarianceStamped (motion capture); default %(default)s')
    cal.add_argument('--segment', type=number_type('a segment length', 0.0, 600.0, low_open=True, unit='s'),
                     default=0.5, help='ground-truth samples this far apart make one interval (default %(default)s s)')
    cal.add_argument('--start-pose', type=pose_type, action='append', default=None, metavar='X,Y,THETA',
                     help="a session's measured start pose [m, m, rad], one per BAG in order (instead of a track)")
    cal.add_argument('--end-pose', type=pose_type, action='append', default=None, metavar='X,Y,THETA',
                     help="a session's measured end pose [m, m, rad], one per BAG in order")
    cal.add_argument('--measurement-std', type=_pair, default=None, metavar='M,RAD',
                     help='standard deviation of one measured position coordinate [m] and heading [rad] (default: '
                          '0.005,0.005 for measured poses, 0,0 for a track: the residuals alone)')
    cal.add_argument('--simulate', type=Path, default=None, metavar='BAG',
                     help='record a simulated calibration session to BAG instead of calibrating')
    cal.add_argument('--routes', action='store_true',
                     help='walk the S-shaped, turn-around and five random routes in the simulator with odometry')
    cal.add_argument('--wheel-radius-scale', type=scale, default=1.0,
                     help="the plant's wheel radius over the model's (--simulate, --routes)")
    cal.add_argument('--half-track-scale', type=scale, default=1.0,
                     help="the plant's half track over the model's (--simulate, --routes)")
    cal.add_argument('--plant-params', type=Path, default=None,
                     help="the plant's parameter file before scaling (default: config/walkassist.yaml)")
    cal.add_argument('--length', type=number_type('a straight run', 0.0, 100.0, low_open=True, unit='m'), default=5.0,
                     help='--simulate: length of each straight run (default %(default)s m)')
    cal.add_argument('--laps', type=number_type('a number of laps', 1, 100, integer=True), default=1,
                     help='--simulate: out, about-turn, back, about-turn; this many times (default %(default)s)')
    cal.add_argument('--truth-noise', type=_pair, default=(0.0, 0.0), metavar='M,RAD',
                     help='--simulate: white noise of the ground truth (a motion capture), m and rad')
    cal.add_argument('--encoder-counts', type=number_type('encoder counts per revolution', 0, 10**7, integer=True),
                     default=4096, help='--simulate: encoder counts per wheel revolution (default %(default)s)')
    cal.add_argument('--seed', type=SEED, default=0)
    cal.add_argument('--gyro-noise', type=number_type('a gyro noise', 0.0, 1.0, unit='rad/s'), default=0.005,
                     help="--routes: the gyro's noise per reading at 200 Hz (default %(default)s rad/s)")
    cal.add_argument('--no-gyro', action='store_true', help='--routes: odometry from the wheels alone')
    cal.add_argument('--tolerance', type=number_type('a tolerance', 0.0, 100.0, low_open=True, unit='m'), default=0.05,
                     help='--routes: largest true end error [m] that passes (default %(default)s m)')
    cal.add_argument('--overwrite', action='store_true', help='replace an existing --out file or --simulate bag')
    cal.add_argument('--json', action='store_true', help='print one JSON object instead of the table')
    cal.set_defaults(func=cmd_calibrate)
    return cal


def _plant(args: argparse.Namespace) -> Any:

    robot = load_config(args.plant_params).robot
    return dataclasses.replace(robot, wheel_radius=robot.wheel_radius * args.wheel_radius_scale,
                               half_track=robot.half_track * args.half_track_scale)


def _simulate(args: argparse.Namespace) -> int:

    if args.simulate.exists() and not args.overwrite:
        raise CliError(f'--simulate {args.simulate}: exists; pass --overwrite to replace it')
    plant = _plant(args)
    route = CalibrationRoute(length=args.length, laps=args.laps, encoder_counts=args.encoder_counts,
                             truth_noise=args.truth_noise[0], truth_heading_noise=args.truth_noise[1], seed=args.seed)
    session = simulate_session(plant, route)
    write_session(session, args.simulate, overwrite=args.overwrite)
    out = {'bag': str(args.simulate), 'plant_wheel_radius': plant.wheel_radius, 'plant_half_track': plant.half_track,
           'duration': (int(session.wheel_ns[-1]) - int(session.wheel_ns[0])) * 1e-9,
           'wheel_states': len(session.wheel_ns), 'ground_truth': len(session.truth_ns)}
    if args.json:
        print(json.dumps(out))
    else:
        print(f'walkassist calibrate: simulated session ({args.laps} x {args.length:g} m out and back, about-turns '
              f'on the spot) recorded to {args.simulate}: {out["duration"]:.1f} s, {out["wheel_states"]} '
              f'wheel_states, {out["ground_truth"]} ground_truth; plant wheel radius {plant.wheel_radius:.6g} m, '
              f'half track {plant.half_track:.6g} m')
    return 0


def _routes(args: argparse.Namespace) -> int:

    model = load_config(args.params)
    sensors = odometry_sensors(args.params, gyro_noise=args.gyro_noise, use_gyro=not args.no_gyro)
    rows = check_routes(model, _plant(args), sensors)
    ok = all(r['goal_reached'] and r['true_error'] <= args.tolerance for r in rows)
    if args.json:
        print(json.dumps({'routes': rows, 'tolerance': args.tolerance, 'ok': ok}))
    else:
        print(f'walkassist calibrate --routes: model r {model.robot.wheel_radius:.6g} m, b '
              f'{model.robot.half_track:.6g} m; plant x{args.wheel_radius_scale:g} r, x{args.half_track_scale:g} b; '
              f'odometry {"wheels alone" if args.no_gyro else f"wheels + gyro ({args.gyro_noise:g} rad/s)"}')
        print(f'{"route":12} {"reached":>7} {"true end error":>15} {"believed":>10} {"1-sigma":>9}')
        for r in rows:
            print(f'{r["route"]:12} {str(r["goal_reached"]):>7} {r["true_error"]:13.4f} m {r["believed_error"]:8.4f} m '
                  f'{r["sigma"]:7.4f} m')
        worst = max(r['true_error'] for r in rows)
        print(f'worst true end error {worst:.4f} m: {"within" if ok else "BEYOND"} {args.tolerance:g} m')
    return 0 if ok else 1


def _estimate(args: argparse.Namespace) -> int:

    if args.out is not None:
        if args.out.is_dir():
            raise CliError(f'--out {args.out}: is a directory; --out names a parameter file')
        if args.out.exists() and not args.overwrite:
            raise CliError(f'--out {args.out}: exists; pass --overwrite to replace it')
        check_parent(args.out, '--out')
    model = load_config(args.params).robot
    starts, ends = args.start_pose or [], args.end_pose or []
    poses = bool(starts or ends)
    if poses and not (len(starts) == len(ends) == len(args.bags)):
        raise CliError(f'measured poses: one --start-pose and one --end-pose per BAG, got {len(starts)} and '
                       f'{len(ends)} for {len(args.bags)} bag(s)')
    dist_std, turn_std = args.measurement_std or ((0.005, 0.005) if poses else (0.0, 0.0))
    eqs = None
    for k, bag in enumerate(args.bags):
        if poses:
            e = pose_bag_equations(bag, starts[k], ends[k], model.wheel_radius, model.half_track,
                                   distance_std=dist_std, turn_std=turn_std)
        else:
            e = bag_equations(bag, truth_topic=args.truth_topic, segment=args.segment,
                              distance_std=dist_std, turn_std=turn_std)
        eqs = e if eqs is None else eqs + e
    assert eqs is not None
    cal = calibrate(eqs, model.wheel_radius, model.half_track)
    if args.out is not None:
        source = 'measured start and end poses' if poses else f'the ground truth {args.truth_topic}'
        write_parameter_file(cal, args.out, base=args.params, comment=[
            'walkassist calibrate: robot.wheel_radius, robot.half_track and odom.*_std estimated from',
            f'{", ".join(str(b) for b in args.bags)} ({source}); base parameters: '
            f'{args.params or "config/walkassist.yaml"}'])
    if args.json:
        print(json.dumps({**cal.summary(), 'out': str(args.out) if args.out else None}))
        return 0
    s = cal.summary()
    print(f'walkassist calibrate: {len(args.bags)} session(s), {cal.distance_rows} distance rows '
          f'({cal.distance:.3f} m), {cal.turn_rows} turn rows ({cal.turn:.3f} rad)')
    print(f'{"":13} {"model":>10} {"estimate":>10} {"1-sigma":>9} {"change":>9}')
    for name, key, m in (('wheel radius', 'wheel_radius', model.wheel_radius),
                         ('half track', 'half_track', model.half_track)):
        print(f'{name:13} {m:10.6f} {s[key]:10.6f} {s[key + "_std"]:9.2e} {100 * s[key + "_change"]:+8.3f} %  (m)')
    print(f'residual rms: {cal.distance_rms:.3g} m, {cal.turn_rms:.3g} rad')
    if args.out is not None:
        print(f'parameters: {args.out} (walkassist sim --params {args.out} --pose odometry; ros2 run walkassist_ros '
              f'mpc_controller --ros-args --params-file {args.out})')
    return 0


def cmd_calibrate(args: argparse.Namespace) -> int:
    """``walkassist calibrate``: estimate (BAG...), --simulate or --routes (see the module docstring)."""
    uses = [bool(args.bags), args.simulate is not None, args.routes]
    if sum(uses) != 1:
        raise CliError('calibrate: give session bags to calibrate from, or --simulate BAG, or --routes (one of them)')
    if args.simulate is not None:
        return _simulate(args)
    if args.routes:
        return _routes(args)
    return _estimate(args)
