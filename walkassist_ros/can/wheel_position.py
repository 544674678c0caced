"""A drive's feedback position: unwrapping its wrapping counts, and refusing a jump its velocity cannot explain.

A feedback frame whose position moved further than its velocity allows over the frame
interval (``1.5 max(|w_prev|, |w|) dt + position_tolerance`` [rad], dt [s] the larger of the
receive interval and the frames counted times the DBC cycle) is refused. After
``position_rebase_frames`` such frames that agree with each other (an encoder that
restarted elsewhere) the position is re-based: the unwrapped position goes on from where
it was, without the jump.
"""

from __future__ import annotations

from typing import Any

from walkassist_ros.can.driver_config import DriverConfig
from walkassist_ros.can.protocol import FrameSpec, Layout
from walkassist_ros.can.streams import Stream, Wheel

__all__ = ['PositionCheck', 'position_delta']


def position_delta(spec: FrameSpec, signal: str, raw: int, ref: int) -> int:
    """Counts from ``ref`` to ``raw`` of a wrapping position signal (the shorter way round)."""
    mod = 1 << spec.message.get_signal_by_name(signal).length
    delta = (raw - ref) % mod
    return delta - mod if delta >= mod // 2 else delta


class PositionCheck:
    """The plausibility check and the unwrapping of the module doc, for the drives of ``layout``."""

    def __init__(self, layout: Layout, config: DriverConfig, rad_per_count: float) -> None:
        """Keep the layout (signal names), the limits and the count size [rad]."""
        self.layout = layout
        self.config = config
        self.rad_per_count = rad_per_count

    def _plausible(self, st: Stream, dec: Any, raw: int, velocity: float, ref: tuple[int, float, float, int | None],
                   now: float) -> tuple[bool, float, float]:
        """Whether the move from ``ref`` (raw, velocity, receive time, counter) to this frame fits the velocities.

        Returns (plausible, move [rad], allowed [rad]).
        """
        d = self.layout.drive(st.device)
        ref_raw, ref_v, ref_t, ref_counter = ref
        move = position_delta(dec.spec, d.position, raw, ref_raw) * self.rad_per_count
        cycle = st.spec.cycle_time or self.config.default_timeout / self.config.timeout_cycles
        frames = 1
        if dec.counter is not None and ref_counter is not None:
            frames = (dec.counter - ref_counter) % st.spec.counter_modulus or st.spec.counter_modulus
        dt = max(frames * cycle, now - ref_t)
        allowed = 1.5 * max(abs(ref_v), abs(velocity)) * dt + self.config.position_tolerance
        return abs(move) <= allowed, move, allowed

    def check(self, w: Wheel, st: Stream, dec: Any, now: float) -> tuple[str | None, str | None]:
        """(why the frame is refused, why the position was re-based): None, None for a plausible frame.

        Re-bases ``w`` after ``position_rebase_frames`` refused frames that agree with each other.
        """
        if w.raw is None or st.last_rx is None or now - st.last_rx > st.timeout:
            w.suspect, w.suspects = None, 0
            return None, None  # no recent reference: the first frame (after silence) sets it
        d = self.layout.drive(st.device)
        raw = int(dec.values[d.position])
        velocity = float(dec.values[d.velocity])
        ok, move, allowed = self._plausible(st, dec, raw, velocity, (w.raw, w.velocity, st.last_rx, w.counter), now)
        if ok:
            w.suspect, w.suspects = None, 0
            return None, None
        agree = w.suspect is not None and self._plausible(st, dec, raw, velocity, w.suspect, now)[0]
        w.suspects = w.suspects + 1 if agree else 1
        last_suspect = w.suspect
        w.suspect = (raw, velocity, now, dec.counter)
        if w.suspects >= self.config.position_rebase_frames and last_suspect is not None:
            # a lasting offset (an encoder that restarted elsewhere): go on from here without the jump
            w.counts += position_delta(dec.spec, d.position, raw, last_suspect[0]) - \
                position_delta(dec.spec, d.position, raw, w.raw)
            rebased = (f'{st.device}: position offset by {move:.4g} rad for {w.suspects} frames of '
                       f'{dec.spec.name}: re-based (the unwrapped position goes on without the jump)')
            w.suspect, w.suspects = None, 0
            return None, rebased
        return (f'{st.device}: position moved {move:.4g} rad in one {dec.spec.name} frame while the velocity '
                f'allows {allowed:.3g} rad: frame refused as implausible'), None

    def accept(self, w: Wheel, st: Stream, dec: Any) -> None:
        """Store an accepted feedback frame in ``w``: unwrap the position, keep velocity, status, counter."""
        d = self.layout.drive(st.device)
        values = dec.values
        raw = int(values[d.position])
        if w.raw is None:
            w.counts = raw
        else:
            w.counts += position_delta(dec.spec, d.position, raw, w.raw)
        w.raw = raw
        w.counter = dec.counter
        w.velocity = float(values[d.velocity])
        w.status = {s: int(values[s]) for s in (d.enabled, d.brake, d.watchdog, d.torque_limited) if s in values}
        w.status.update({s: int(values[s]) for s in dec.spec.fault_signals})
