"""``walkassist walk``: the ROS 2 node graph with the mock hardware on a scenario, beside the simulator."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from walkassist_ros.cli.args import TIMEOUT, CliError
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
from walkassist_ros.control.params import Mode
from walkassist_ros.session.paramfiles import plant_values
from walkassist_ros.sim.walk import SCENARIOS, SimOptions, at_goal, run_walk

__all__ = ['add_parsers', 'cmd_walk']


def cmd_walk(args: argparse.Namespace) -> int:
    """Run the node graph (planner, mpc_controller, mock_hardware) in one process; exit 1 if the goal is not reached."""
    from walkassist_ros.session.graph import result_table as graph_table
    from walkassist_ros.session.graph import run_graph

    if args.record and Path(args.record).exists() and not args.overwrite:
        raise CliError(f'--record {args.record}: exists; pass --overwrite to replace it')
    config = config_of(args)
    scenario = scenario_of(args)
    if at_goal(scenario.start, scenario.goal, config.guidance.waypoint_tolerance):
        # nothing to walk: the planner would plan an empty route, which the controller waits past
        message = 'goal reached at once: the start is the goal (the node graph was not started)'
        if args.json:
            print(json.dumps({'scenario': scenario.name, 'goal_reached': True, 'duration': 0.0, 'message': message}))
        else:
            print(f'walkassist walk: {scenario.name}: {message}')
        return 0
    plant = plant_of(args, config)
    overrides = []
    if plant is not None:
        from rclpy.parameter import Parameter

        overrides = [Parameter(k, value=v) for k, v in plant_values(args.plant_params).items()]
    result = run_graph(scenario, config, real_time=args.real_time, executor=args.executor,
                       timeout=args.timeout, record=args.record, record_overwrite=args.overwrite,
                       hardware=args.hardware, mock_overrides=overrides)
    sim = None
    if not args.no_compare:
        sim = run_walk(scenario, config, SimOptions(user=plant.user) if plant is not None else None,
                       plant_robot=plant.robot if plant is not None else None,
                       plant_terrain=plant.terrain if plant is not None else None)
    if args.json:
        out = result.summary()
        if sim is not None:
            out['walkassist_sim'] = sim.summary()
        print(json.dumps(out, default=json_default))
    else:
        print(graph_table(result, sim))
    return 0 if result.goal_reached else not_reached('walk', result.message)


def add_parsers(add: Adder) -> None:
    """Add ``walk`` through the CLI's ``add(name, **kwargs)``."""
    walk = add('walk', help='the ROS 2 node graph with the mock hardware on a scenario (one process)')
    walk.add_argument('--scenario', choices=sorted(SCENARIOS), default='s_shape')
    add_route_options(walk)
    walk.add_argument('--mode', choices=[m.value for m in Mode], default=None)
    walk.add_argument('--params', type=Path, default=None, help=PARAMS_HELP)
    walk.add_argument('--plant-params', type=Path, default=None, metavar='FILE', help=PLANT_HELP)
    walk.add_argument('--real-time', action='store_true', help='run at wall-clock pace (default: simulated time)')
    walk.add_argument('--executor', choices=('events', 'single', 'multi'), default='events',
                      help='rclpy executor of the graph (default: %(default)s, the fastest here)')
    walk.add_argument('--timeout', type=TIMEOUT, default=600.0, help='wall-clock limit, s')
    walk.add_argument('--no-compare', action='store_true', help='do not run walkassist sim beside it')
    walk.add_argument('--json', action='store_true', help='print one JSON object instead of the table')
    walk.add_argument('--hardware', choices=('can', 'cia402', 'topics'), default='can',
                      help='can: the real CAN driver and sensor nodes against the mock on a virtual CAN bus '
                           '(default); cia402: the same with the wheel drives as CANopen CiA 402 drives; '
                           'topics: the mock stands in for the drivers at topic level (faster)')
    walk.add_argument('--record', default=None, metavar='BAG', help='record the session to this bag directory')
    walk.add_argument('--overwrite', action='store_true', help='replace an existing bag at --record')
    walk.set_defaults(func=cmd_walk)
