"""The ``walkassist`` command line (commands.py), its argument types (args.py), ``walkassist calibrate``."""

from __future__ import annotations

from .args import CliError
from .commands import main

__all__ = ['CliError', 'main']
