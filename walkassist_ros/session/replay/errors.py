"""The replay's error: a bag that cannot be replayed (a missing topic or type, a bad argument)."""

from __future__ import annotations

from walkassist_ros.bag.errors import BagError


class ReplayError(BagError):
    """A session cannot be replayed (missing topic, wrong type, the controller did not answer, bad parameters)."""
