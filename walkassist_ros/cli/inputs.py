"""What the commands share of their inputs: the parameter file, the simulated walker, the route."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path
from typing import Any

from walkassist_ros.cli.args import pose_type
from walkassist_ros.control.params import Config, Mode
from walkassist_ros.control.path import Pose2D
from walkassist_ros.session.paramfiles import load_config, load_plant, route_from_file
from walkassist_ros.sim.walk import SCENARIOS, Scenario

__all__ = ['PARAMS_HELP', 'PLANT_HELP', 'Adder', 'add_route_options', 'config_of', 'load_params', 'plant_of',
           'scenario_of']

#: ``add(name, **kwargs)``: a sub-command's parser, with the common options (--verbose).
Adder = Callable[..., argparse.ArgumentParser]

PARAMS_HELP = "ROS 2 parameter file (default: config/walkassist.yaml); read with ROS's own parser"
PLANT_HELP = ('mock_hardware parameter file of the simulated walker (plant.robot.*, plant.terrain.*, user.*), '
              "apart from the controller's --params (docs/nodes.md, mock_hardware)")


def load_params(path: Path | None) -> Config:
    """The library Config from a ROS 2 parameter file (ROS's parser and rules; default config/walkassist.yaml)."""
    return load_config(path)


def config_of(args: argparse.Namespace) -> Config:
    """The Config of ``--params``, with ``--mode`` if given."""
    config = load_params(args.params)
    if getattr(args, 'mode', None):
        config = config.replace(mode=Mode(args.mode))
    return config


def plant_of(args: argparse.Namespace, config: Config) -> Any:
    """The simulated walker of ``--plant-params`` (None: the controller's model)."""
    if getattr(args, 'plant_params', None) is None:
        return None

    return load_plant(args.plant_params, config)


def scenario_of(args: argparse.Namespace) -> Scenario:
    """The named scenario with the route of the parameter file's planner section, then --start and --goal."""
    base = SCENARIOS[args.scenario]
    start, goal = route_from_file(args.params)
    start = args.start or start
    goal = args.goal or goal
    if start is None and goal is None:
        return base
    s = Pose2D(*start) if start is not None else base.start
    g = Pose2D(*goal) if goal is not None else base.goal
    return Scenario('route', s, g)


def add_route_options(parser: argparse.ArgumentParser) -> None:
    """Add ``--start`` and ``--goal`` (poses that override the scenario's route)."""
    parser.add_argument('--start', type=pose_type, default=None, metavar='X,Y,THETA',
                        help="start pose [m, m, rad] (default: the scenario's, or the params file's planner start.*)")
    parser.add_argument('--goal', type=pose_type, default=None, metavar='X,Y,THETA',
                        help="goal pose [m, m, rad] (default: the scenario's, or the params file's planner goal.*)")
