"""Replay a recorded session through the real mpc_controller node (docs/bags.md, "Replay")."""

from __future__ import annotations

from .compare import Comparison
from .errors import ReplayError
from .node import INPUTS, OUTPUTS
from .params import yaml_parameters
from .run import ORDERS, ReplayResult, default_output, replay

__all__ = ['INPUTS', 'ORDERS', 'OUTPUTS', 'Comparison', 'ReplayError', 'ReplayResult', 'default_output', 'replay',
           'yaml_parameters']
