"""A short recorded graph session (mock_hardware, mpc_controller, planner, recorder), shared by the replay tests."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from pathlib import Path

#: Walk time of the recorded session, s (short: the tests replay it several times).
SESSION_S = 1.5


def record(path: Path) -> Path:
    """Record the S-shaped scenario for SESSION_S s of walk time into ``path``."""
    from walkassist_ros.session.record import record_session

    return record_session(path, until=SESSION_S)


def copy_bag(src: Path, dst: Path, *, drop: Iterable[str] = (), retype: dict[str, str] | None = None,
             damage: Callable[[int, str, bytes], bytes] | None = None) -> Path:
    """Copy bag ``src`` to ``dst`` without the topics ``drop``; ``retype`` renames a topic's type (data kept).

    ``damage(k, topic, data)``, if given, returns the data stored for the k-th message copied.
    """
    from walkassist_ros.bag import Reader, Writer

    drop = set(drop)
    retype = retype or {}
    with Reader(src) as r, Writer(dst, trim=False) as w:
        for name, info in r.topics.items():
            if name not in drop:
                w.add_topic(name, retype.get(name, info.type), info.offered_qos_profiles)
        for k, m in enumerate(r.messages([t for t in r.topics if t not in drop])):
            w.write(m.topic, m.log_time_ns, damage(k, m.topic, m.data) if damage is not None else m.data)
    return dst


def messages(path: Path) -> list[tuple[str, int, bytes]]:
    """(topic, log time, raw CDR) of every message of the bag, in log-time order."""
    from walkassist_ros.bag import Reader

    with Reader(path) as r:
        return [(m.topic, m.log_time_ns, m.data) for m in r.messages()]
