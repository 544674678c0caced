"""The hold-out routes on which a plant unlike the controller's model is tried (load, wheels, track).

The S-shaped and turn-around routes of Section VII, five goals drawn at random (numpy
``default_rng(14)``: x uniform in [-6, 6] m, y in [2, 8] m, heading in [-pi, pi) rad,
rounded; every one reached by the nominal model, all across the slope of the default
terrain), a straight downhill route, and the paper's experiment route (0, 0, pi/2) ->
(4, 5, pi/2), walked at 7 N (Section VIII). Poses in m, m, rad.
"""

from __future__ import annotations

import math

from walkassist_ros.control.path import Pose2D
from walkassist_ros.sim.walk import SCENARIOS, Scenario

__all__ = ['EXPERIMENT', 'EXPERIMENT_FORCE', 'RANDOM_ROUTES', 'TRIAL_ROUTES']

_START = Pose2D(0.0, 0.0, math.pi / 2)

#: Five random goals from the S-shaped start (see the module docstring for how they were drawn).
RANDOM_ROUTES: tuple[Scenario, ...] = tuple(
    Scenario(f'random_{k}', _START, goal) for k, goal in enumerate((
        Pose2D(3.97, 4.17, 1.274), Pose2D(4.32, 5.85, 0.304), Pose2D(3.15, 6.3, -0.206),
        Pose2D(0.87, 6.48, -2.742), Pose2D(1.76, 6.42, -0.636)))
)

#: The paper's experiment route (Section VIII); its user pushed about EXPERIMENT_FORCE [N].
EXPERIMENT = Scenario('experiment', _START, Pose2D(4.0, 5.0, math.pi / 2))
EXPERIMENT_FORCE = 7.0

#: Every hold-out route by name: s_shape, turn_around, random_0..4, downhill, experiment.
TRIAL_ROUTES: dict[str, Scenario] = {
    sc.name: sc for sc in (
        SCENARIOS['s_shape'], SCENARIOS['turn_around'], *RANDOM_ROUTES,
        Scenario('downhill', Pose2D(0.0, 6.0, -math.pi / 2), Pose2D(0.0, 0.5, -math.pi / 2)), EXPERIMENT,
    )
}
