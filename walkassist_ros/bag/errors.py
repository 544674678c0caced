"""Errors of the bag subpackage."""

from __future__ import annotations


class BagError(Exception):
    """A bag cannot be written, read or recovered."""


class ReaderError(BagError):
    """A bag cannot be read: missing, empty, truncated, corrupt or not a bag."""


class WriterError(BagError):
    """A bag cannot be written."""
