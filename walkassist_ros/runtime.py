"""What the package's long loops share with the interpreter: the garbage collector kept out of their way."""

from __future__ import annotations

import contextlib
import gc
from collections.abc import Iterator

__all__ = ['gc_frozen']


@contextlib.contextmanager
def gc_frozen(*, collect: bool = False) -> Iterator[None]:
    """The objects alive now left out of the cyclic collector's passes while the block runs.

    A node's start-up leaves a few hundred thousand objects (modules, message types, numpy,
    scipy) that live as long as the process; every full collection that the short-lived
    objects of the sample path trigger would walk them all (a pause of 50-75 ms here, once
    in the first seconds of a run, in the middle of a control period). Frozen, they are
    skipped; what the block allocates is collected as usual. ``collect``: collect first,
    so that start-up garbage is not frozen with them. Only when nothing else has frozen
    objects (``gc.unfreeze`` would thaw those too).
    """
    if gc.get_freeze_count():
        yield
        return
    if collect:
        gc.collect()
    gc.freeze()  # garbage among them is collected after unfreeze, as it would have been
    try:
        yield
    finally:
        gc.unfreeze()
