"""Fixtures of the bag tests: bags written from the sample messages."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from bag_samples import WALKER_TYPES, make_message


@pytest.fixture
def walker_bag(tmp_path: Path) -> Callable[..., Path]:
    """A factory writing a bag with ``n`` messages of each walker type (1 ms apart); returns its path."""
    def make(n: int = 5, name: str = 'session', **kwargs: Any) -> Path:
        from walkassist_ros.bag import Writer

        path = tmp_path / name
        with Writer(path, **kwargs) as writer:
            for topic, msgtype in WALKER_TYPES:
                writer.add_topic(topic, msgtype)
            t = 1_700_000_000_000_000_000
            for i in range(n):
                for topic, msgtype in WALKER_TYPES:
                    writer.write_message(topic, make_message(msgtype, i), t)
                    t += 1_000_000
        return path
    return make
