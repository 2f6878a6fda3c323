"""CiA 301 constants every profile and the simulator share: NMT codes, COB-IDs, EMCY meanings.

One place, so a profile, its simulated device and the id checks cannot drift apart on what
the standard fixes. The NMT codes and the EMCY classes are canopen's (a dependency already);
the COB-IDs are the predefined connection set's (CiA 301 §7.3.3), which canopen writes inline.
What is a device's own convention (scales, signs, wraps, a layout's codes) does not belong here.
"""
from __future__ import annotations

from canopen.emcy import EmcyError
from canopen.nmt import NMT_COMMANDS, NMT_STATES

# NMT commands (byte 0 of an NMT frame, COB-ID 0x000)
NMT_START = NMT_COMMANDS["OPERATIONAL"]                       # 0x01
NMT_STOP = NMT_COMMANDS["STOPPED"]                            # 0x02
NMT_PRE_OPERATIONAL = NMT_COMMANDS["PRE-OPERATIONAL"]         # 0x80
NMT_RESET_NODE = NMT_COMMANDS["RESET"]                        # 0x81
NMT_RESET_COMM = NMT_COMMANDS["RESET COMMUNICATION"]          # 0x82

# NMT states as a heartbeat reports them (byte 0 of 0x700+node); 0x00 is the boot-up message
_STATE = {name: code for code, name in NMT_STATES.items()}
STATE_BOOTUP = _STATE["INITIALISING"]                         # 0x00
STATE_STOPPED = _STATE["STOPPED"]                             # 0x04
STATE_OPERATIONAL = _STATE["OPERATIONAL"]                     # 0x05
STATE_PRE_OPERATIONAL = _STATE["PRE-OPERATIONAL"]             # 0x7F
STATE_NAMES = {STATE_BOOTUP: "boot-up", STATE_STOPPED: "stopped", STATE_OPERATIONAL: "operational",
               STATE_PRE_OPERATIONAL: "pre-operational"}

# COB-IDs of the predefined connection set: function code base + node id (1..127)
NMT_ID = 0x000
EMCY_BASE, SDO_TX_BASE, SDO_RX_BASE, HEARTBEAT_BASE = 0x080, 0x580, 0x600, 0x700


def emcy_id(node: int) -> int:
    """The node's EMCY frame."""
    return EMCY_BASE + node


def sdo_tx_id(node: int) -> int:
    """The node's SDO server response (server → client)."""
    return SDO_TX_BASE + node


def sdo_rx_id(node: int) -> int:
    """The node's SDO server request (client → server)."""
    return SDO_RX_BASE + node


def heartbeat_id(node: int) -> int:
    """The node's heartbeat and boot-up frame."""
    return HEARTBEAT_BASE + node


# EMCY error codes the shipped devices send (CiA 301 / CiA 402 codes)
EMCY_NO_ERROR, EMCY_OVERCURRENT, EMCY_OVERVOLTAGE, EMCY_HARDWARE, EMCY_MASTER_LOST = \
    0x0000, 0x2310, 0x3210, 0x5000, 0x8130
EMCY_TEXT = {EMCY_NO_ERROR: "error reset / no error", EMCY_OVERCURRENT: "over-current",
             EMCY_OVERVOLTAGE: "over-voltage", EMCY_HARDWARE: "device hardware fault",
             EMCY_MASTER_LOST: "master lost (heartbeat/life guard or SYNC timeout)"}


def emcy_text(code: int) -> str:
    """An emergency code's meaning: the exact one if it is a code above, else canopen's class of it."""
    text = EMCY_TEXT.get(code)
    if text is not None:
        return text
    cls = EmcyError(code, 0, b"", 0.0).get_desc().lower().removesuffix(" error")
    return f"{cls} error 0x{code:04X}" if cls else f"error code 0x{code:04X}"
