"""The CiA 402 device control state machine, written as data (CiA 402-2 §6.3, canopen's p402 style).

One table serves both sides: the rig walks it to bring a drive to "operation enabled", the
simulated drive follows it to answer controlwords. States are decoded from the statusword
with the standard masks; commands from the controlword with theirs. Anything the table
does not list is refused (the state stays), so a skipped "shutdown" leaves a drive in
"switch on disabled", while 0x0F in "ready to switch on" is the legal combined 3+4.
"""
from __future__ import annotations

NOT_READY = "not ready to switch on"
SWITCH_ON_DISABLED = "switch on disabled"
READY = "ready to switch on"
SWITCHED_ON = "switched on"
OPERATION_ENABLED = "operation enabled"
QUICK_STOP = "quick stop active"
FAULT_REACTION = "fault reaction active"
FAULT = "fault"

# statusword: (mask, value) → state; the first match wins (the masks are the standard's)
STATUS_DECODE: tuple[tuple[int, int, str], ...] = (
    (0x4F, 0x00, NOT_READY),
    (0x4F, 0x40, SWITCH_ON_DISABLED),
    (0x6F, 0x21, READY),
    (0x6F, 0x23, SWITCHED_ON),
    (0x6F, 0x27, OPERATION_ENABLED),
    (0x6F, 0x07, QUICK_STOP),
    (0x4F, 0x0F, FAULT_REACTION),
    (0x4F, 0x08, FAULT),
)

# the statusword a drive reports in each state (bits 0..6; bit 4 voltage enabled, bit 5 quick stop off)
STATUS_WORD: dict[str, int] = {
    NOT_READY: 0x0000, SWITCH_ON_DISABLED: 0x0040, READY: 0x0021, SWITCHED_ON: 0x0023,
    OPERATION_ENABLED: 0x0027, QUICK_STOP: 0x0007, FAULT_REACTION: 0x000F, FAULT: 0x0008,
}
SW_VOLTAGE_ENABLED, SW_WARNING, SW_REMOTE, SW_TARGET_REACHED, SW_INTERNAL_LIMIT = 0x10, 0x80, 0x200, 0x400, 0x800

# controlword commands: (mask, value) (CiA 402 table 4); fault reset is the rising edge of bit 7
SHUTDOWN, SWITCH_ON, ENABLE_OPERATION, DISABLE_VOLTAGE, QUICK_STOP_CMD, DISABLE_OPERATION = (
    "shutdown", "switch on", "enable operation", "disable voltage", "quick stop", "disable operation")
COMMAND_DECODE: tuple[tuple[int, int, str], ...] = (
    (0x82, 0x00, DISABLE_VOLTAGE),
    (0x86, 0x02, QUICK_STOP_CMD),
    (0x87, 0x06, SHUTDOWN),
    (0x8F, 0x07, SWITCH_ON),          # also "disable operation" from operation enabled (transition 5)
    (0x8F, 0x0F, ENABLE_OPERATION),   # "switch on + enable operation" from ready to switch on (3+4)
)
CONTROLWORD: dict[str, int] = {SHUTDOWN: 0x0006, SWITCH_ON: 0x0007, ENABLE_OPERATION: 0x000F,
                               DISABLE_VOLTAGE: 0x0000, QUICK_STOP_CMD: 0x0002}
CW_FAULT_RESET = 0x0080

# (state, command) → (next state, transition numbers); the standard's table, nothing else
TRANSITIONS: dict[tuple[str, str], tuple[str, str]] = {
    (SWITCH_ON_DISABLED, SHUTDOWN): (READY, "2"),
    (READY, SWITCH_ON): (SWITCHED_ON, "3"),
    (READY, ENABLE_OPERATION): (OPERATION_ENABLED, "3+4"),
    (SWITCHED_ON, ENABLE_OPERATION): (OPERATION_ENABLED, "4"),
    (OPERATION_ENABLED, SWITCH_ON): (SWITCHED_ON, "5"),
    (SWITCHED_ON, SHUTDOWN): (READY, "6"),
    (READY, DISABLE_VOLTAGE): (SWITCH_ON_DISABLED, "7"),
    (READY, QUICK_STOP_CMD): (SWITCH_ON_DISABLED, "7"),
    (OPERATION_ENABLED, SHUTDOWN): (READY, "8"),
    (OPERATION_ENABLED, DISABLE_VOLTAGE): (SWITCH_ON_DISABLED, "9"),
    (SWITCHED_ON, DISABLE_VOLTAGE): (SWITCH_ON_DISABLED, "10"),
    (SWITCHED_ON, QUICK_STOP_CMD): (SWITCH_ON_DISABLED, "10"),
    (OPERATION_ENABLED, QUICK_STOP_CMD): (QUICK_STOP, "11"),
    (QUICK_STOP, DISABLE_VOLTAGE): (SWITCH_ON_DISABLED, "12"),
    (QUICK_STOP, ENABLE_OPERATION): (OPERATION_ENABLED, "16"),
}
# the rig's walk to operation enabled: the command to send in each state (None: wait)
WALK: dict[str, str | None] = {
    NOT_READY: None, FAULT_REACTION: None, SWITCH_ON_DISABLED: SHUTDOWN, READY: SWITCH_ON,
    SWITCHED_ON: ENABLE_OPERATION, QUICK_STOP: DISABLE_VOLTAGE, OPERATION_ENABLED: None,
}


def decode_state(statusword: int) -> str:
    for mask, value, state in STATUS_DECODE:
        if statusword & mask == value:
            return state
    return f"unknown (statusword 0x{statusword:04X})"


def decode_command(controlword: int) -> str | None:
    for mask, value, command in COMMAND_DECODE:
        if controlword & mask == value:
            return command
    return None


def next_state(state: str, controlword: int, previous_controlword: int) -> tuple[str, str | None]:
    """The state after ``controlword`` arrives in ``state``: (state, transition number or None)."""
    if state == FAULT:
        if controlword & CW_FAULT_RESET and not previous_controlword & CW_FAULT_RESET:
            return SWITCH_ON_DISABLED, "15"
        return state, None
    if controlword & CW_FAULT_RESET:
        return state, None           # bit 7 set: no other command is decoded
    command = decode_command(controlword)
    if command is None:
        return state, None
    hit = TRANSITIONS.get((state, command))
    return hit if hit is not None else (state, None)
