"""The hold-out routes: every one is reached by the nominal model (plant = model)."""

from __future__ import annotations

import pytest

from walkassist_ros.sim.trials import EXPERIMENT_FORCE, TRIAL_ROUTES
from walkassist_ros.sim.user import UserForce
from walkassist_ros.sim.walk import SimOptions, run_walk


@pytest.mark.parametrize('name', sorted(TRIAL_ROUTES))
def test_the_nominal_model_reaches_every_trial_route(name: str) -> None:
    """Plant equal to the model: the goal within 1 mm."""
    opts = SimOptions(user=UserForce(mean=EXPERIMENT_FORCE)) if name == 'experiment' else None
    result = run_walk(TRIAL_ROUTES[name], options=opts)
    assert result.goal_reached, result.message
    assert abs(result.final_error['x']) < 1e-3 and abs(result.final_error['y']) < 1e-3
