"""``walkassist sim`` and ``walkassist trials``: the guided walk in the simulator (no ROS), its table and log."""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
from pathlib import Path
from typing import Any

from walkassist_ros.cli.args import COUNTS, SEED, CliError, figure_dir, force_noise_type, new_file, number_type
from walkassist_ros.cli.inputs import (
    PARAMS_HELP,
    PLANT_HELP,
    Adder,
    add_route_options,
    config_of,
    plant_of,
    scenario_of,
)
from walkassist_ros.cli.output import json_default, not_reached
from walkassist_ros.control.params import Config, Mode
from walkassist_ros.control.terrain import terrain_from_config
from walkassist_ros.session.calibrate import odometry_sensors
from walkassist_ros.sim.plots import write_figures
from walkassist_ros.sim.trials import TRIAL_ROUTES, mass_factors, run_trials, trials_table
from walkassist_ros.sim.walk import LOG_COLUMNS, PAPER, POSE_SOURCES, SCENARIOS, SimOptions, SimResult, run_walk

__all__ = ['add_parsers', 'cmd_sim', 'cmd_trials', 'result_table', 'write_log']

_ACCEL_NOISE = number_type('an accelerometer noise', 0.0, 100.0, unit='m/s^2')


def _plant_summary(plant: Any, config: Config) -> dict[str, Any]:
    """The plant where it differs from the model, for --json: robot fields (plant, model), terrain, user."""
    u = plant.user
    return {'robot': {k: {'plant': a, 'model': b} for k, a, b in
                      ((k, *v) for k, v in plant.differs(config.robot).items())},
            'terrain': dict(plant.terrain_config) if plant.terrain_config is not None else 'model',
            'user': {'mean': u.mean, 'ripple': u.ripple, 'period': u.period,
                     'release_after': u.release_after if math.isfinite(u.release_after) else None}}


def _plant_line(plant: Any, config: Config) -> str:
    """One line: how the simulated walker differs from the controller's model."""
    diffs = ', '.join(f'{k} {a:g} (model {b:g})' for k, (a, b) in plant.differs(config.robot).items())
    terrain = 'its own terrain' if plant.terrain_config is not None else "the model's terrain"
    return f'plant: {diffs or "the model robot"}; {terrain}; user push {plant.user.mean:g} N'


def _fmt(value: Any, unit: str = '', digits: int = 3) -> str:
    if value is None:
        return '-'
    if isinstance(value, float):
        if value != 0 and (abs(value) < 1e-2 or abs(value) >= 1e4):
            return f'{value:.{digits}g}{unit}' if abs(value) >= 1e4 else f'{value:.2e}{unit}'
        return f'{value:.{digits}f}{unit}'
    return f'{value}{unit}'


def result_table(result: SimResult) -> str:
    """Our figures beside the paper's (Section VII), as text."""
    paper = PAPER.get(result.scenario, {})
    err = result.final_error
    pe = paper.get('final_error') or (None, None, None)
    rows = [
        ('waypoints before the goal', len(result.path.waypoints) - 1, paper.get('waypoints'), ''),
        ('goal reached', result.goal_reached, True, ''),
        ('final error x', abs(err['x']), pe[0], ' m'),
        ('final error y', abs(err['y']), pe[1], ' m'),
        ('final error theta', abs(err['theta']), pe[2], ' rad'),
        ('duration', result.duration, None, ' s'),
        ('mean speed', result.mean_speed, paper.get('mean_speed'), ' m/s'),
        ('max turn rate', result.max_turn_rate, paper.get('max_turn_rate'), ' rad/s'),
        ('user energy', result.user_energy, paper.get('user_energy') if result.mode == 'active' else
         paper.get('user_energy_brakes_only'), ' J'),
        ('user energy, brakes only', result.user_energy_brakes_only, paper.get('user_energy_brakes_only'), ' J'),
        ('m g (z_end - z_start)', result.gravity_energy,
         (paper['user_energy_brakes_only'] - paper['user_energy']) if paper.get('user_energy') else None, ' J'),
        *((('believed error x (odometry)', abs(result.believed_error['x']), None, ' m'),
           ('believed error y (odometry)', abs(result.believed_error['y']), None, ' m'),
           ('believed error theta (odometry)', abs(result.believed_error['theta']), None, ' rad'))
          if result.believed_error is not None else ()),
        ('min brake gain K', result.min_gain, None, ' N m s/rad'),
        ('mass estimate (load)', result.mass_log[-1][1] if result.mass_log else None, None, ' kg'),
        ('MPC step p50', result.mpc_step_ms['p50'], 0.2, ' ms'),
    ]
    width = max(len(r[0]) for r in rows)
    lines = [f'walkassist sim: {result.scenario}, {result.mode} mode: {result.message}',
             f'{"":{width}}  {"ours":>14}  {"paper":>14}']
    for name, ours, theirs, unit in rows:
        lines.append(f'{name:{width}}  {_fmt(ours, unit):>14}  {_fmt(theirs, unit):>14}')
    return '\n'.join(lines)


def write_log(result: SimResult, path: Path) -> None:
    """The plant's time series as CSV with a header row (t,x,y,z,theta,v,omega,tau_r,tau_l,K_r,K_l,F)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open('w', newline='', encoding='utf-8') as fh:
        w = csv.writer(fh)
        w.writerow(LOG_COLUMNS)
        cols = [result.log[c] for c in LOG_COLUMNS]
        for row in zip(*cols):
            w.writerow([f'{v:.9g}' for v in row])


def cmd_sim(args: argparse.Namespace) -> int:
    """Simulate a guided walk and print the result table or JSON; exit 1 when the goal is not reached."""
    if args.log is not None:
        new_file(args.log, args.overwrite, '--log')
    if args.plot is not None:
        figure_dir(args.plot, args.overwrite, '--plot')
    config = config_of(args)
    scenario = scenario_of(args)
    plant = plant_of(args, config)
    opts = SimOptions(force_noise=args.force_noise, seed=args.seed, encoder_counts=args.encoder_counts,
                      accel_noise=args.accel_noise, **({'user': plant.user} if plant is not None else {}))
    if args.pose == 'odometry':

        opts = dataclasses.replace(opts, pose='odometry',
                                   odometry=odometry_sensors(args.params, gyro_noise=args.gyro_noise))
    result = run_walk(scenario, config, opts, plant_robot=plant.robot if plant is not None else None,
                      plant_terrain=plant.terrain if plant is not None else None)
    if args.log:
        write_log(result, Path(args.log))
    if args.plot:

        terrain = terrain_from_config(config.terrain, config.base_dir)
        waypoints = [(w.x, w.y, w.theta) for w in result.path.waypoints]
        files = write_figures(result.log, Path(args.plot), waypoints=waypoints,
                              height=terrain.height, path_xy=result.path.sample(0.05),
                              title=f'{result.scenario}, {result.mode} mode')
        if not args.json:
            print('figures: ' + ', '.join(str(f) for f in files))
    if args.json:
        out = result.summary()
        if plant is not None:
            out['plant'] = _plant_summary(plant, config)
        print(json.dumps(out, default=json_default))
    else:
        if plant is not None:
            print(_plant_line(plant, config))
        print(result_table(result))
        if args.log:
            print(f'time series: {args.log}')
    return 0 if result.goal_reached else not_reached('sim', result.message)


def _mass_factors(text: str) -> tuple[float, ...]:

    try:
        return mass_factors(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def cmd_trials(args: argparse.Namespace) -> int:
    """The hold-out routes with the plant's mass off the model's: a table (or JSON); exit 1 if one is not reached."""
    routes = args.routes.split(',') if args.routes else ['s_shape', 'turn_around', *(f'random_{k}' for k in range(5))]
    unknown = [r for r in routes if r not in TRIAL_ROUTES]
    if unknown:
        raise CliError(f'--routes: unknown route(s) {", ".join(unknown)}; choose from {", ".join(TRIAL_ROUTES)}')
    config = config_of(args)
    trials = run_trials(args.mass, routes, config)
    if args.json:
        print(json.dumps([dataclasses.asdict(t) for t in trials], default=json_default))
    else:
        print(f'walkassist trials: {config.mode.value} mode, model mass {config.robot.mass:g} kg, load estimate '
              f'{"on" if config.load.enabled else "off"}')
        print(trials_table(trials))
    return 0 if all(t.reached for t in trials) else 1


def add_parsers(add: Adder) -> None:
    """Add ``sim`` and ``trials`` through the CLI's ``add(name, **kwargs)``."""
    sim = add('sim', help="simulate a guided walk (the paper's Section VII)")
    sim.add_argument('--scenario', choices=sorted(SCENARIOS), default='s_shape')
    add_route_options(sim)
    sim.add_argument('--mode', choices=[m.value for m in Mode], default=None,
                     help='active (brakes + gravity compensation) or passive (brakes only); default from --params')
    sim.add_argument('--params', type=Path, default=None, help=PARAMS_HELP)
    sim.add_argument('--plant-params', type=Path, default=None, metavar='FILE', help=PLANT_HELP)
    sim.add_argument('--force-noise', type=force_noise_type, default=0.0, metavar='FRACTION',
                     help='force sensor noise, uniform within this fraction of F, drawn each period')
    sim.add_argument('--seed', type=SEED, default=0)
    sim.add_argument('--encoder-counts', type=COUNTS, default=0,
                     help='encoder counts per wheel revolution (0: ideal)')
    sim.add_argument('--accel-noise', type=_ACCEL_NOISE, default=0.0, help='accelerometer noise, m/s^2 per axis')
    sim.add_argument('--pose', choices=POSE_SOURCES, default='ideal',
                     help="the guidance's pose: ideal (the true pose) or odometry (as the node: the plant's encoders "
                          "and a gyro, the model's r and b, odom.* of --params)")
    sim.add_argument('--gyro-noise', type=number_type('a gyro noise', 0.0, 1.0, unit='rad/s'), default=0.0,
                     help='--pose odometry: the gyro noise per reading at 200 Hz, rad/s')
    sim.add_argument('--json', action='store_true', help='print one JSON object instead of the table')
    sim.add_argument('--plot', type=Path, default=None, metavar='DIR', help='write PNG figures like Figs. 5-10')
    sim.add_argument('--log', type=Path, default=None, metavar='FILE', help='write the time series as CSV')
    sim.add_argument('--overwrite', action='store_true', help='replace an existing --log file or --plot figures')
    sim.set_defaults(func=cmd_sim)

    trials = add('trials', help="the hold-out routes with the plant's mass off the controller's model")
    trials.add_argument('--mass', type=_mass_factors, default=_mass_factors('0.6:1.6:0.1'), metavar='FACTORS',
                        help="plant mass over the model's: FIRST:LAST:STEP or a list (default 0.6:1.6:0.1)")
    trials.add_argument('--routes', default='', metavar='NAMES',
                        help='comma-separated routes of sim/trials.py (default: s_shape, turn_around, random_0..4)')
    trials.add_argument('--mode', choices=[m.value for m in Mode], default=None)
    trials.add_argument('--params', type=Path, default=None, help=PARAMS_HELP)
    trials.add_argument('--json', action='store_true', help='print one JSON list instead of the table')
    trials.set_defaults(func=cmd_trials)
