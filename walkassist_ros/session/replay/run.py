"""Replay a recorded session through the real mpc_controller node, deterministically, as fast as it goes.

:func:`replay` builds the node of ``walkassist_ros.nodes.mpc_controller`` (its public
constructor, in this process, in a private rclpy Context, ``use_sim_time: true``, in a
namespace of its own; :mod:`.node`) with the parameters of :mod:`.params`, feeds it the
recorded inputs (``waypoints``, ``user_force``, ``imu``, ``wheel_states``) on simulated time
taken from the bag in lock-step (:mod:`.loop`), writes a bag with the inputs as recorded and
the controller's new outputs, and compares the replayed commands with the recorded ones
(:mod:`.compare`). docs/bags.md, "Replay", describes it for users.
"""

from __future__ import annotations

import math
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from walkassist_ros.bag.errors import ReaderError
from walkassist_ros.bag.reader import Reader
from walkassist_ros.bag.writer import Writer
from walkassist_ros.runtime import gc_frozen
from walkassist_ros.session.replay.compare import COMPARED, Comparison, compare, status_time, walk_time
from walkassist_ros.session.replay.errors import ReplayError
from walkassist_ros.session.replay.loop import ProgressFn, run_loop
from walkassist_ros.session.replay.node import INPUTS, OUTPUTS, ControllerSession
from walkassist_ros.session.replay.params import read_parameters
from walkassist_ros.session.series import find_topics

__all__ = ['ORDERS', 'ReplayResult', 'default_output', 'replay']

_TRANSPORTS = ('direct', 'topics')
#: Order of the inputs within one instant (see the module doc, 1.).
ORDERS = ('auto', 'contract', 'recorded')
#: Output chunks are closed by size only (no wall-clock flush interval).
_NO_TIME_FLUSH = math.inf


# -------------------------------------------------------------------------------------------------
# Results
# -------------------------------------------------------------------------------------------------


@dataclass
class ReplayResult:
    """What :func:`replay` did: paths, counts, timing and the comparison."""

    bag: Path
    out: Path
    transport: str
    #: Order of the inputs within an instant: 'contract' or 'recorded'.
    order: str
    inputs: int
    outputs: dict[str, int]
    #: Span of the replayed session's log times, s.
    sim_duration: float
    #: Wall time of the lock-step loop (reading, controller, writing), s.
    wall_time: float
    comparisons: list[Comparison] = field(default_factory=list)
    #: The parameters the controller ran with (name -> value) and where they came from.
    parameters: dict[str, Any] = field(default_factory=dict, repr=False)
    parameter_sources: list[str] = field(default_factory=list)
    #: Walk time zero (the first wheel_states stamp), ns.
    t0_ns: int = 0
    tolerance: float = 0.0

    @property
    def real_time_factor(self) -> float:
        """Session seconds replayed per wall second."""
        return self.sim_duration / self.wall_time if self.wall_time > 0 else math.inf

    def comparison(self, topic: str) -> Comparison | None:
        """The comparison of ``topic`` (relative name, e.g. 'wheel_torque_cmd')."""
        return next((c for c in self.comparisons if c.topic == topic), None)

    @property
    def identical(self) -> bool:
        """True if every recorded sample of the compared topics was replayed and matched within the tolerance."""
        return all(c.diverged == 0 and c.matched == c.recorded for c in self.comparisons)

    def format(self) -> str:
        """The text ``walkassist replay`` prints."""
        lines = [
            f'replayed {self.bag} -> {self.out} ({self.transport}, {self.order} order): {self.inputs} input messages, '
            f'{self.sim_duration:.2f} s of session in {self.wall_time:.2f} s '
            f'({self.real_time_factor:.1f} x real time)',
            f'parameters: {"; ".join(self.parameter_sources)}',
            'outputs: ' + ', '.join(f'{k} {v}' for k, v in self.outputs.items()),
        ]
        if self.comparisons:
            lines.append(f'recorded vs replayed (tolerance {self.tolerance:g}; first divergence in walk time):')
            lines.append(f'{"topic":<18} {"quantity":<18} {"matched":>13} {"max diff":>11} {"mean diff":>11} '
                         f'{"diverged":>8} {"first diverg.":>12}')
            lines += [c.row() for c in self.comparisons]
        else:
            lines.append('no recorded outputs to compare with')
        return '\n'.join(lines)


def default_output(bag: str | os.PathLike[str]) -> Path:
    """``<bag>_replay`` beside the bag (for a .mcap file, beside its directory name)."""
    path = Path(bag)
    stem = path.stem if path.suffix == '.mcap' else path.name
    return path.with_name(f'{stem}_replay')


# -------------------------------------------------------------------------------------------------
# Parameters
# -------------------------------------------------------------------------------------------------


# -------------------------------------------------------------------------------------------------
# The replay
# -------------------------------------------------------------------------------------------------


def replay(bag: str | os.PathLike[str], params: str | os.PathLike[str] | None = None,
           out: str | os.PathLike[str] | None = None, *, overwrite: bool = False, transport: str = 'direct',
           tolerance: float = 1e-6, timeout: float = 5.0, progress: ProgressFn | None = None,
           quiet: bool = True, compression: str = 'zstd', order: str = 'auto') -> ReplayResult:
    """Replay the session in ``bag`` through the mpc_controller node; write ``out``; compare (see the module doc).

    ``params``: a ROS 2 parameter YAML for the controller (overrides what the bag recorded).
    ``out`` defaults to ``<bag>_replay``; an existing one is replaced only with ``overwrite``.
    ``transport``: 'direct' (the subscription callbacks, fastest) or 'topics' (DDS, in lock-step).
    ``order`` of the inputs within one instant (equal log times): 'contract' (/clock, waypoints,
    user_force, imu, wheel_states, as the topic-level mock publishes them), 'recorded' (as the
    recorder received them), 'auto' (contract if the bag's /parameter_events show a
    mock_hardware with ``interface: topics``, else recorded).
    ``tolerance`` [the compared unit: N m, m, N m s/rad] separates equal from diverging samples.
    ``timeout`` [s, wall]: how long the 'topics' transport waits for the controller to take a message.
    ``progress(done, total)`` is called with the messages handled so far.
    Raises ReaderError (bag missing, corrupt, ...), ReplayError (missing topic or type, ...),
    WriterError (``out`` exists), ParameterError (a parameter the controller refuses).
    """
    if transport not in _TRANSPORTS:
        msg = f'transport must be one of {", ".join(_TRANSPORTS)}, got {transport!r}'
        raise ReplayError(msg)
    if order not in ORDERS:
        msg = f'order must be one of {", ".join(ORDERS)}, got {order!r}'
        raise ReplayError(msg)
    bag = Path(bag)
    out_path = Path(out) if out is not None else default_output(bag)
    with Reader(bag) as reader:
        try:
            found, ns = find_topics(reader.topics, [*INPUTS, '/clock', '/parameter_events', *COMPARED],
                                    required=('wheel_states', 'user_force', 'imu', 'waypoints'),
                                    path=reader.path, purpose='replay')
        except ReaderError as err:
            raise ReplayError(str(err)) from None
        if out_path.resolve() == reader.path.resolve():
            msg = f'{out_path}: the output bag cannot be the input bag'
            raise ReplayError(msg)
        p = read_parameters(reader, found, ns, params)
        if order == 'auto':
            order = 'contract' if p.mock_interface == 'topics' else 'recorded'
        out_names = {rel: rel if rel.startswith('/') else f'{ns}/{rel}' for rel in OUTPUTS}
        feed = {found[r]: r for r in (*INPUTS, '/clock') if r in found}
        recorded_out = {found[r]: r for r in COMPARED if r in found}
        # trim=False: the inputs are copied as recorded, the outputs are canonical (exact length) already
        writer = Writer(out_path, overwrite=overwrite, compression=compression, autoflush=False,
                        flush_interval=_NO_TIME_FLUSH, trim=False,
                        custom_data={'walkassist.replay_of': str(reader.path.name)})
        writer.open()
        session: ControllerSession | None = None
        try:
            for topic in feed:
                info = reader.topics[topic]
                writer.add_topic(topic, info.type, info.offered_qos_profiles,
                                 type_description_hash=info.type_description_hash or None)
            session = ControllerSession(p.values, out_names, writer, transport, timeout, quiet)
            with gc_frozen():
                result = run_loop(reader, session, writer, feed, recorded_out, p, progress, order == 'contract')
        except BaseException:
            # an incomplete replay bag would mislead: remove what this call wrote
            if session is not None:
                session.close()
                session = None
            writer.close()
            shutil.rmtree(out_path, ignore_errors=True)
            raise
        finally:
            if session is not None:
                session.close()
            writer.close()
    recorded_rows, t0_ns, inputs, span, wall = result
    when = walk_time(t0_ns)
    comparisons = [compare(rel, recorded_rows[rel], session.taken[rel], tolerance,
                           when if rel != 'guidance_status' else status_time(t0_ns))
                   for rel in COMPARED if rel in recorded_rows]
    return ReplayResult(bag=reader.path, out=out_path, transport=transport, order=order, inputs=inputs,
                        outputs=dict(session.counts), sim_duration=span, wall_time=wall,
                        comparisons=comparisons, parameters=p.values, parameter_sources=p.sources, t0_ns=t0_ns,
                        tolerance=tolerance)


# -------------------------------------------------------------------------------------------------
# A recorded session (tests, benchmarks)
# -------------------------------------------------------------------------------------------------
