"""Errors of the guidance library."""

from __future__ import annotations


class ControlError(Exception):
    """Base class of the guidance library's errors."""


class ParameterError(ControlError, ValueError):
    """A parameter is missing, of the wrong type, or out of its range."""


class PlanningError(ControlError):
    """A path or trajectory cannot be planned for the given input."""
