"""The CiA 402 state machine on the drive's side: the statusword of each state, the device control commands.

CiA 402's table of device control commands (controlword bits 0-3): Shutdown (x110),
Switch On (0111), Enable Operation (1111), Disable Voltage (xx0x), Quick Stop (x01x); the
transitions a drive takes by itself (Not Ready to Switch On and Fault Reaction Active move
on, Quick Stop Active falls to Switch On Disabled for the quick-stop options 1-4). The
fault reset (a rising edge of bit 7) is the drive's to judge (:mod:`walkassist_ros.can.emulated_drive`).
"""

from __future__ import annotations

from walkassist_ros.can.cia402_profile import State

__all__ = ['REMOTE', 'STATUS', 'automatic', 'commanded']

#: The statusword of each state (bits 0-6).
STATUS = {
    State.NOT_READY_TO_SWITCH_ON: 0x0000, State.SWITCH_ON_DISABLED: 0x0040, State.READY_TO_SWITCH_ON: 0x0031,
    State.SWITCHED_ON: 0x0033, State.OPERATION_ENABLED: 0x0037, State.QUICK_STOP_ACTIVE: 0x0017,
    State.FAULT_REACTION_ACTIVE: 0x000F, State.FAULT: 0x0008,
}
#: Statusword bit 9: remote (the drive follows the controlword).
REMOTE = 1 << 9


def commanded(s: State, cw: int, quick_stop_option: int) -> State | None:
    """The state the controlword ``cw`` moves a drive in state ``s`` to (None: it stays; no fault reset here)."""
    disable_voltage = cw & 0x02 == 0
    quick_stop = not disable_voltage and cw & 0x04 == 0
    shutdown = cw & 0x07 == 0x06
    switch_on = cw & 0x0F == 0x07
    enable = cw & 0x0F == 0x0F
    if s == State.SWITCH_ON_DISABLED:
        if shutdown:
            return State.READY_TO_SWITCH_ON
    elif s == State.READY_TO_SWITCH_ON:
        if switch_on or enable:
            return State.SWITCHED_ON
        if disable_voltage or quick_stop:
            return State.SWITCH_ON_DISABLED
    elif s == State.SWITCHED_ON:
        if enable:
            return State.OPERATION_ENABLED
        if shutdown:
            return State.READY_TO_SWITCH_ON
        if disable_voltage or quick_stop:
            return State.SWITCH_ON_DISABLED
    elif s == State.OPERATION_ENABLED:
        if switch_on:
            return State.SWITCHED_ON
        if shutdown:
            return State.READY_TO_SWITCH_ON
        if disable_voltage:
            return State.SWITCH_ON_DISABLED
        if quick_stop:
            return State.QUICK_STOP_ACTIVE
    elif s == State.QUICK_STOP_ACTIVE:
        if disable_voltage:
            return State.SWITCH_ON_DISABLED
        if enable and 5 <= quick_stop_option <= 8:
            return State.OPERATION_ENABLED
    return None


def automatic(s: State, quick_stop_option: int) -> State | None:
    """The transition a drive in state ``s`` takes by itself (one per SYNC or tick), or None."""
    if s == State.NOT_READY_TO_SWITCH_ON:
        return State.SWITCH_ON_DISABLED
    if s == State.FAULT_REACTION_ACTIVE:
        return State.FAULT
    if s == State.QUICK_STOP_ACTIVE and quick_stop_option in (1, 2, 3, 4):
        return State.SWITCH_ON_DISABLED
    return None
