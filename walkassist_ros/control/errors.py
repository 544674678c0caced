"""Errors of the guidance library."""

from __future__ import annotations


class ControlError(Exception):
    """Base class of the guidance library's errors."""


class ParameterError(ControlError, ValueError):
    """A parameter is missing, of the wrong type, or out of its range."""


class PlanningError(ControlError):
    """A path or trajectory cannot be planned for the given input."""


class StepOverrun(PlanningError):
    """A guidance step ran past its time budget; ``where`` it was cut short, after ``elapsed`` [s]."""

    def __init__(self, where: str, elapsed: float) -> None:
        """Name the search loop that saw the budget run out, and the time spent [s]."""
        super().__init__(f'step budget exceeded in the {where} after {elapsed:.6f} s')
        self.where = where
        self.elapsed = elapsed


class CalibrationError(ControlError):
    """Sessions from which the wheel radius or half track cannot be estimated (too short, no turns, mismatched)."""
