"""The ``walkassist`` command line (main.py), its argument types (args.py), ``walkassist calibrate``."""

from __future__ import annotations

from .args import CliError
from .main import main

__all__ = ['CliError', 'main']
