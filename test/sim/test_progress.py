"""The progress monitor in closed loop: every run that cannot reach its goal ends with its ERROR soon after the stall.

And every run that reaches its goal (the nominal model on every trial route, 25 % force
noise, pauses, slope-map errors, odd pushes) gives no WARN at all.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import pytest

from walkassist_ros.control.params import Config, Mode, RobotParams
from walkassist_ros.control.progress import MESSAGES, STOP_TEXT, ReferencePath
from walkassist_ros.control.terrain import Terrain, terrain_from_config
from walkassist_ros.sim.trials import EXPERIMENT_FORCE, TRIAL_ROUTES
from walkassist_ros.sim.user import UserForce
from walkassist_ros.sim.walk import STALL_TAIL, SimOptions, SimResult, run_walk

CONFIG = Config()
PERIOD = CONFIG.guidance.period
#: The ERROR comes within this many periods of the true stall: stall_error is 16 periods, and the
#: monitor sees the state once a period (the stall and the ERROR each fall between two steps) while
#: the walker may still creep by less than min_advance (measured: 16.1 to 17.9 periods).
WITHIN_PERIODS = 19


def _heavier(scale: float) -> RobotParams:
    return dataclasses.replace(CONFIG.robot, mass=CONFIG.robot.mass * scale)


def _true_stall(r: SimResult, config: Config = CONFIG) -> float:
    """Stall time from the plant's true state: the first time its distance to go came within min_advance of its least.

    The distance to go is the monitor's (straight to the current waypoint, then along the
    reference path), of the plant's logged pose, up to the monitor's ERROR; after the stall
    time the walker never advanced by min_advance again.
    """
    assert r.progress is not None
    terrain = terrain_from_config(config.terrain)
    start = r.measurements[0]
    from walkassist_ros.control.path import Pose2D

    ref = ReferencePath(Pose2D(start.x, start.y, start.theta), r.path.waypoints,
                        lambda y: terrain.eval_scalar(y)[1])
    steps = np.array([o.t for o in r.outputs])
    index = [o.waypoint_index for o in r.outputs]
    t, x, y = r.log['t'], r.log['x'], r.log['y']
    keep = t <= r.progress.t
    d = np.array([ref.distance_to_go(float(xi), float(yi), index[max(int(np.searchsorted(steps, ti, 'right')) - 1, 0)])
                  for ti, xi, yi in zip(t[keep], x[keep], y[keep])])
    return float(t[keep][np.argmax(d <= d.min() + config.progress.min_advance)])


@dataclass(frozen=True)
class _Case:
    route: str
    mass: float = 1.0
    mode: Mode = Mode.ACTIVE
    force: float = 10.0
    reason: str = 'stall'
    #: The controller's load estimate (docs/load.md): off for the cases of a model that does not know
    #: the load (what the monitor must catch without it), on where even the estimate cannot help.
    estimate: bool = False

    def config(self) -> Config:
        """The controller's Config of the case."""
        return CONFIG.replace(mode=self.mode, load=dataclasses.replace(CONFIG.load, enabled=self.estimate))


FAILING = {
    'brakes only uphill (passive, 10 N)': _Case('s_shape', mode=Mode.PASSIVE, reason='held'),
    'brakes only uphill (passive, 5 N)': _Case('turn_around', mode=Mode.PASSIVE, force=5.0, reason='held'),
    'load 1.3x, S-shaped route': _Case('s_shape', 1.3),
    'load 1.6x, random_2': _Case('random_2', 1.6),
    'load 1.3x, experiment at 7 N': _Case('experiment', 1.3, force=EXPERIMENT_FORCE),
    'load 0.7x, downhill': _Case('downhill', 0.7),
    'load 0.7x, turn-around': _Case('turn_around', 0.7),
    "load 2.0x, beyond the estimate's bound (robot.mass + load.max_payload), random_2":
        _Case('random_2', 2.0, estimate=True),
}


@pytest.mark.parametrize('name', sorted(FAILING))
def test_a_run_that_cannot_reach_its_goal_ends_with_the_monitors_error(name: str) -> None:
    """Not reached, stalled: the monitor's WARN then ERROR within WITHIN_PERIODS of the true stall; the run ends."""
    case = FAILING[name]
    config = case.config()
    r = run_walk(TRIAL_ROUTES[case.route], config, SimOptions(user=UserForce(mean=case.force)),
                 plant_robot=_heavier(case.mass))
    assert not r.goal_reached and r.stalled
    assert r.progress is not None and r.progress.reason == case.reason
    assert r.message.startswith(f'{MESSAGES[case.reason]}: {STOP_TEXT} (no progress since t = ')
    assert f'ERROR at t = {r.progress.t:.2f} s' in r.message
    stall = _true_stall(r, config)
    assert r.progress_warned is not None and r.progress_error is not None
    # the first WARN may come before the stall (repeated starts), never later than stall_warn after it
    assert r.progress_warned <= stall + (WITHIN_PERIODS - 8) * PERIOD
    assert stall + config.progress.stall_error - PERIOD <= r.progress_error <= stall + WITHIN_PERIODS * PERIOD
    assert r.duration <= r.progress_error + STALL_TAIL  # ends early, not at the time limit
    assert r.summary()['progress']['level'] == 'ERROR'


@pytest.mark.parametrize('name', ['load 1.3x, S-shaped route', 'brakes only uphill (passive, 10 N)'])
def test_the_stopped_walker_is_held_on_the_slope(name: str) -> None:
    """After the ERROR the walker brakes to a standstill on the slope and the holding brake holds it: no roll."""
    case = FAILING[name]
    r = run_walk(TRIAL_ROUTES[case.route], case.config(), plant_robot=_heavier(case.mass))
    assert r.progress_error is not None
    t, v, z = r.log['t'], r.log['v'], r.log['z']
    after = t >= r.progress_error
    assert np.min(v[after]) > -CONFIG.guidance.standstill_speed  # never rolls back
    standing = np.nonzero(after & (v == 0.0))[0]
    assert len(standing) and t[-1] - t[standing[0]] >= 0.5
    assert np.all(v[standing[0]:] == 0.0) and np.ptp(z[standing[0]:]) == 0.0
    assert abs(math.sin(np.arctan(terrain_from_config(CONFIG.terrain).eval_scalar(float(r.log['y'][-1]))[1]))) > 0.01


class _Pausing:
    """The paper's push F = 10 (1 + 0.1 sin(pi t / 2)) N, let go during the given windows [s]."""

    def __init__(self, *windows: tuple[float, float]) -> None:
        self.windows = windows
        self.push = UserForce()

    def __call__(self, t: float) -> float:
        return 0.0 if any(a <= t < b for a, b in self.windows) else self.push(t)


def _map(**change: float) -> Terrain:
    return terrain_from_config({**CONFIG.terrain, **change})


_TRUE = terrain_from_config(CONFIG.terrain)
REACHING = {
    **{f'nominal {name}': (name, SimOptions(user=UserForce(mean=EXPERIMENT_FORCE))
                           if name == 'experiment' else None, {}) for name in TRIAL_ROUTES},
    **{f'25 % force noise, {route}, seed {seed}': (route, SimOptions(force_noise=0.25, seed=seed), {})
       for route in ('s_shape', 'turn_around') for seed in range(3)},
    **{f'pauses, {route}': (route, SimOptions(user=_Pausing((6.0, 9.0), (15.0, 16.5))), {})  # type: ignore[arg-type]
       for route in ('s_shape', 'turn_around')},
    **{f'slope map {label}, {route}': (route, None, {'terrain': _map(**change), 'plant_terrain': _TRUE})
       for route in ('s_shape', 'turn_around')
       for label, change in (('20 % steeper', {'height': 0.36}), ('20 % flatter', {'height': 0.24}),
                             ('shifted +0.5 m', {'center': 3.5}), ('shifted -0.5 m', {'center': 2.5}))},
    **{f'push {label}, {route}': (route, SimOptions(user=user), {})
       for route in ('s_shape', 'turn_around')
       for label, user in (('5 N', UserForce(mean=5.0)), ('+-50 % at 0.3 Hz', UserForce(ripple=0.5, period=1 / 0.3)))},
}


@pytest.mark.parametrize('name', sorted(REACHING))
def test_a_run_that_reaches_its_goal_gives_no_warning(name: str) -> None:
    """The goal within 0.05 m and the monitor OK at every step (no WARN, no re-plan)."""
    route, opts, kw = REACHING[name]
    r = run_walk(TRIAL_ROUTES[route], CONFIG, opts, **kw)
    assert r.goal_reached, r.message
    assert math.hypot(r.final_error['x'], r.final_error['y']) < 0.05
    assert r.progress_warned is None and r.progress is None
    worst = max((o.progress.level for o in r.outputs if o.progress is not None), default=0)
    assert worst == 0
    assert all(o.progress.values.get('replans', 0.0) == 0.0 for o in r.outputs if o.progress is not None)
