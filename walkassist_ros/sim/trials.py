"""The hold-out routes on which a plant unlike the controller's model is tried (load, wheels, track).

The S-shaped and turn-around routes of Section VII, five goals drawn at random (numpy
``default_rng(14)``: x uniform in [-6, 6] m, y in [2, 8] m, heading in [-pi, pi) rad,
rounded; every one reached by the nominal model, all across the slope of the default
terrain), a straight downhill route, and the paper's experiment route (0, 0, pi/2) ->
(4, 5, pi/2), walked at 7 N (Section VIII). Poses in m, m, rad.

:func:`run_trials` walks them with the plant's mass a factor of the model's (``walkassist
trials --mass 0.6:1.6:0.1``) and :func:`trials_table` prints the grid.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

from walkassist_ros.control.params import Config
from walkassist_ros.control.path import Pose2D
from walkassist_ros.sim.user import UserForce
from walkassist_ros.sim.walk import SCENARIOS, Scenario, SimOptions, run_walk

__all__ = ['EXPERIMENT', 'EXPERIMENT_FORCE', 'RANDOM_ROUTES', 'TRIAL_ROUTES', 'TRIAL_TOLERANCE', 'Trial',
           'mass_factors', 'run_trials', 'trials_table']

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


#: Largest end error [m] on the true pose that counts as reaching the goal in a trial.
TRIAL_TOLERANCE = 0.05


@dataclass(frozen=True, slots=True)
class Trial:
    """One hold-out run: plant mass over the model's, route, and what it gave.

    ``reached``: the goal within TRIAL_TOLERANCE on the true pose; the end error [m], the
    duration [s], the final load estimate [kg], the run's message.
    """

    factor: float
    route: str
    reached: bool
    error: float
    duration: float
    mass_estimate: float
    message: str


def mass_factors(text: str) -> tuple[float, ...]:
    """``'0.6:1.6:0.1'`` (first:last:step, both ends included) or ``'0.6,1.3'`` as mass factors.

    Raises ValueError with the reason for anything else (non-finite, not positive, more than 101).
    """
    try:
        if ':' in text:
            first, last, step = (float(x) for x in text.split(':'))
            if not (math.isfinite(first) and math.isfinite(last) and math.isfinite(step) and step > 0
                    and last >= first):
                raise ValueError
            n = int(math.floor((last - first) / step + 1e-9))
            values = tuple(round(first + k * step, 10) for k in range(n + 1))
        else:
            values = tuple(float(x) for x in text.split(','))
    except ValueError:
        msg = f'mass factors must be FIRST:LAST:STEP or a comma-separated list, got {text!r}'
        raise ValueError(msg) from None
    if not values or len(values) > 101 or not all(math.isfinite(v) and 0.05 <= v <= 30.0 for v in values):
        msg = f'mass factors must be 1 to 101 numbers in [0.05, 30], got {text!r}'
        raise ValueError(msg)
    return values


def run_trials(factors: Sequence[float], routes: Sequence[str], config: Config | None = None,
               options: SimOptions | None = None) -> list[Trial]:
    """Every route with the plant's mass ``factor`` x the model's (the controller keeps its model), in turn."""
    config = config or Config()
    out = []
    for factor in factors:
        plant = dataclasses.replace(config.robot, mass=config.robot.mass * factor)
        for name in routes:
            opts = options or SimOptions()
            if name == 'experiment':
                opts = dataclasses.replace(opts, user=UserForce(mean=EXPERIMENT_FORCE))
            r = run_walk(TRIAL_ROUTES[name], config, opts, plant_robot=plant)
            error = math.hypot(r.final_error['x'], r.final_error['y'])
            out.append(Trial(factor, name, r.goal_reached and error <= TRIAL_TOLERANCE, error, r.duration,
                             r.mass_log[-1][1] if r.mass_log else config.robot.mass, r.message))
    return out


def trials_table(trials: Sequence[Trial]) -> str:
    """Mass factors down, routes across; each cell the end error [mm] on the true pose, or why it failed."""
    routes = list(dict.fromkeys(t.route for t in trials))
    factors = list(dict.fromkeys(t.factor for t in trials))
    cell = {(t.factor, t.route): t for t in trials}
    width = max(11, *(len(r) for r in routes))
    lines = ['end error on the true pose [mm] (x: goal not reached within '
             f'{TRIAL_TOLERANCE * 1e3:.0f} mm), final load estimate [kg]',
             f'{"mass":>6}  ' + '  '.join(f'{r:>{width}}' for r in routes) + '  estimate']
    for f in factors:
        row = [cell[(f, r)] for r in routes]
        texts = [f'{t.error * 1e3:.1f}' if t.reached else
                 ('x stalled' if 'held' in t.message or 'cannot move' in t.message else f'x {t.error:.2f} m')
                 for t in row]
        est = ', '.join(sorted({f'{t.mass_estimate:.1f}' for t in row}))
        lines.append(f'{f:>5.2f}x  ' + '  '.join(f'{x:>{width}}' for x in texts) + f'  {est}')
    reached = sum(t.reached for t in trials)
    lines.append(f'{reached} of {len(trials)} reached')
    return '\n'.join(lines)
