"""DDS isolation of fleet replay: each task claims a ROS_DOMAIN_ID of its own on its machine, loopback only."""

from __future__ import annotations

import contextlib
import errno
import os
import tempfile
import time
from collections.abc import Iterator, Sequence
from pathlib import Path

__all__ = ['DEFAULT_DOMAINS', 'DOMAINS_ENV', 'DOMAIN_MAX', 'DOMAIN_WAIT_S', 'claim_domain', 'default_domains',
           'environment', 'parse_domains']

#: The environment variable that sets the default range instead, ``FIRST-LAST`` (e.g. 70-79).
DOMAINS_ENV = 'WALKASSIST_FLEET_DOMAINS'
#: ROS_DOMAIN_IDs a fleet replay claims from by default (0 is left to the robots).
DEFAULT_DOMAINS: tuple[int, ...] = tuple(range(1, 102))


#: The largest ROS_DOMAIN_ID a fleet task claims (the RTPS port formula's safe range on Linux).
DOMAIN_MAX = 101


#: Seconds a task waits for a free domain on its machine before it fails.
DOMAIN_WAIT_S = 60.0


def parse_domains(text: str) -> tuple[int, ...]:
    """``FIRST-LAST`` (or one id) as the ROS_DOMAIN_IDs it names, in [0, 101]; ValueError otherwise."""
    first, _, last = text.strip().partition('-')
    try:
        lo, hi = int(first), int(last or first)
    except ValueError:
        lo, hi = -1, -1
    if not 0 <= lo <= hi <= DOMAIN_MAX:
        msg = f'domains must be FIRST-LAST with 0 <= FIRST <= LAST <= {DOMAIN_MAX} (ROS_DOMAIN_IDs), got {text!r}'
        raise ValueError(msg)
    return tuple(range(lo, hi + 1))


def default_domains() -> tuple[int, ...]:
    """The domains of ``$WALKASSIST_FLEET_DOMAINS`` if set, else DEFAULT_DOMAINS (ReplayError if it is malformed)."""
    from walkassist_ros.session.replay.errors import ReplayError

    text = os.environ.get(DOMAINS_ENV, '')
    if not text:
        return DEFAULT_DOMAINS
    try:
        return parse_domains(text)
    except ValueError as err:
        msg = f'{DOMAINS_ENV}: {err}'
        raise ReplayError(msg) from None


@contextlib.contextmanager
def claim_domain(domains: Sequence[int], wait: float = DOMAIN_WAIT_S) -> Iterator[int]:
    """Hold a ROS_DOMAIN_ID of ``domains`` no other task on this machine holds (a lock file per domain).

    The lock is an ``fcntl.flock`` on ``<tmp>/walkassist_fleet_domain_<id>.lock``, released when
    the block ends (or the process dies). Raises ReplayError if none is free within ``wait`` s.
    """
    import fcntl

    from walkassist_ros.session.replay.errors import ReplayError

    if not domains:
        msg = 'no ROS_DOMAIN_ID to claim: the domain range is empty'
        raise ReplayError(msg)
    tmp = Path(tempfile.gettempdir())
    deadline = time.monotonic() + wait
    while True:
        for domain in domains:
            fd = os.open(tmp / f'walkassist_fleet_domain_{domain}.lock', os.O_CREAT | os.O_RDWR, 0o666)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as err:
                os.close(fd)
                if err.errno not in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                    raise
                continue
            try:
                yield domain
            finally:
                fcntl.flock(fd, fcntl.LOCK_UN)
                os.close(fd)
            return
        if time.monotonic() > deadline:
            msg = (f'no free ROS_DOMAIN_ID in {min(domains)}-{max(domains)} on this machine after {wait:g} s '
                   '(every one is held by another fleet replay task)')
            raise ReplayError(msg)
        time.sleep(0.05)


@contextlib.contextmanager
def environment(values: dict[str, str]) -> Iterator[None]:
    """Set environment variables for the block; restore the old values after it."""
    old = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
