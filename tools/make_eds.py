"""Write the EDS files of the simulated CiA 402 drive and CiA 406 encoder (configs/eds/).

    python tools/make_eds.py [OUT_DIR]

The shipped files are this script's output; a lab replaces them with its vendors' EDS/DCF.
"""
from __future__ import annotations

import sys
from pathlib import Path

# CANopen data types
I8, I16, I32, U8, U16, U32, VISIBLE_STRING = 0x0002, 0x0003, 0x0004, 0x0005, 0x0006, 0x0007, 0x0009

# (index, name, [(sub, name, type, access, default, pdo mappable)], object type: 7 var, 8 array, 9 record)
Obj = tuple[int, str, list[tuple[int, str, int, str, str, bool]], int]


def _var(index: int, name: str, dtype: int, access: str, default: str, pdo: bool = False) -> Obj:
    return index, name, [(0, name, dtype, access, default, pdo)], 7


def _comm(index: int, name: str, cob: str, trans: int, tpdo: bool) -> Obj:
    subs = [(0, "Highest sub-index supported", U8, "ro", "5" if tpdo else "2", False),
            (1, "COB-ID", U32, "rw", cob, False), (2, "Transmission type", U8, "rw", str(trans), False)]
    if tpdo:
        subs += [(3, "Inhibit time", U16, "rw", "0", False), (5, "Event timer", U16, "rw", "0", False)]
    return index, name, subs, 9


def _mapping(index: int, name: str, entries: list[str], access: str = "rw") -> Obj:
    subs = [(0, "Number of mapped objects", U8, access, str(len(entries)), False)]
    subs += [(i, f"Mapped object {i}", U32, access, entries[i - 1] if i <= len(entries) else "0", False)
             for i in range(1, 9)]
    return index, name, subs, 9


def _identity(product: int) -> Obj:
    return 0x1018, "Identity object", [
        (0, "Highest sub-index supported", U8, "ro", "4", False), (1, "Vendor-ID", U32, "ro", "0x00000000", False),
        (2, "Product code", U32, "ro", hex(product), False), (3, "Revision number", U32, "ro", "0x00010000", False),
        (4, "Serial number", U32, "ro", "0x00000001", False)], 9


def _communication(device_type: str, product: int, name: str, consumes_heartbeat: bool) -> list[Obj]:
    """The communication objects both devices have (0x1000-0x1018); the drive also watches the
    master's heartbeat (0x1016). The name 0x1008 is longer than 4 bytes: it is read by segmented
    SDO upload (rig probe)."""
    consumer: list[Obj] = [
        (0x1016, "Consumer heartbeat time", [(0, "Number of entries", U8, "ro", "1", False),
                                             (1, "Consumer heartbeat time 1", U32, "rw", "0", False)], 8),
    ] if consumes_heartbeat else []
    return [
        _var(0x1000, "Device type", U32, "ro", device_type),
        _var(0x1001, "Error register", U8, "ro", "0"),
        _var(0x1005, "COB-ID SYNC", U32, "rw", "0x00000080"),
        _var(0x1008, "Manufacturer device name", VISIBLE_STRING, "const", name),
        _var(0x1014, "COB-ID EMCY", U32, "ro", "$NODEID+0x80"),
        *consumer,
        _var(0x1017, "Producer heartbeat time", U16, "rw", "0"),
        _identity(product),
    ]


def drive_objects() -> list[Obj]:
    return [
        *_communication("0x00020192", 0x402, "rig CiA 402 drive", consumes_heartbeat=True),
        _comm(0x1400, "RPDO1 communication parameter", "$NODEID+0x200", 255, False),
        _comm(0x1401, "RPDO2 communication parameter", "$NODEID+0x80000300", 255, False),
        _mapping(0x1600, "RPDO1 mapping parameter", ["0x60400010", "0x20100010"]),
        _mapping(0x1601, "RPDO2 mapping parameter", []),
        _comm(0x1800, "TPDO1 communication parameter", "$NODEID+0x180", 1, True),
        _comm(0x1801, "TPDO2 communication parameter", "$NODEID+0x80000280", 1, True),
        _mapping(0x1A00, "TPDO1 mapping parameter", ["0x60410010", "0x20110010"]),
        _mapping(0x1A01, "TPDO2 mapping parameter", []),
        _var(0x2010, "Voltage command (mV)", I16, "rw", "0", True),
        _var(0x2011, "Voltage actual (mV)", I16, "ro", "0", True),
        _var(0x603F, "Error code", U16, "ro", "0", True),
        _var(0x6040, "Controlword", U16, "rw", "0", True),
        _var(0x6041, "Statusword", U16, "ro", "0", True),
        _var(0x6060, "Modes of operation", I8, "rw", "0", True),
        _var(0x6061, "Modes of operation display", I8, "ro", "0", True),
        _var(0x6007, "Abort connection option code", I16, "rw", "1"),
        _var(0x6071, "Target torque", I16, "rw", "0", True),
        _var(0x6072, "Max torque", U16, "rw", "3000"),
        _var(0x6076, "Motor rated torque (mNm)", U32, "rw", "100"),
        _var(0x6077, "Torque actual value", I16, "ro", "0", True),
        _var(0x607E, "Polarity", U8, "rw", "0"),
        (0x60C2, "Interpolation time period", [(0, "Highest sub-index supported", U8, "ro", "2", False),
                                               (1, "Interpolation time period value", U8, "rw", "1", False),
                                               (2, "Interpolation time index", I8, "rw", "-3", False)], 9),
        _var(0x6502, "Supported drive modes", U32, "ro", "0x00010200"),
    ]


def encoder_objects() -> list[Obj]:
    return [
        # CiA 406 additional information 0x0002: multi-turn absolute rotary encoder (0x6002 spans
        # 4096 turns of 0x6001)
        *_communication("0x00020196", 0x406, "rig CiA 406 encoder", consumes_heartbeat=False),
        _comm(0x1800, "TPDO1 communication parameter", "$NODEID+0x180", 1, True),
        _comm(0x1801, "TPDO2 communication parameter", "$NODEID+0x80000280", 1, True),
        # a fixed mapping, as many encoders have: writes are refused, the rig uses what it reads back
        _mapping(0x1A00, "TPDO1 mapping parameter", ["0x60040020"], access="ro"),
        _mapping(0x1A01, "TPDO2 mapping parameter", [], access="ro"),
        _var(0x6000, "Operating parameters", U16, "rw", "0x0000"),
        _var(0x6001, "Measuring units per revolution", U32, "rw", "4000"),
        _var(0x6002, "Total measuring range in measuring units", U32, "rw", "16384000"),
        _var(0x6003, "Preset value", U32, "rw", "0"),
        _var(0x6004, "Position value", U32, "ro", "0", True),
    ]


def eds_text(file_name: str, product: str, objects: list[Obj]) -> str:
    out = [f"[FileInfo]\nFileName={file_name}\nFileVersion=1\nFileRevision=0\nEDSVersion=4.0\n"
           f"Description={product} (rig's simulated device)\nCreatedBy=tools/make_eds.py\n",
           f"[DeviceInfo]\nVendorName=rig\nProductName={product}\nBaudRate_1000=1\nSimpleBootUpSlave=1\n"
           f"Granularity=8\nNrOfRXPDO={sum(1 for o in objects if 0x1400 <= o[0] < 0x1600)}\n"
           f"NrOfTXPDO={sum(1 for o in objects if 0x1800 <= o[0] < 0x1A00)}\n",
           "[DummyUsage]\nDummy0001=0\nDummy0002=0\nDummy0003=0\nDummy0004=0\nDummy0005=0\nDummy0006=0\n"
           "Dummy0007=0\n"]
    groups = {"MandatoryObjects": [o for o in objects if o[0] in (0x1000, 0x1001, 0x1018)],
              "OptionalObjects": [o for o in objects if o[0] not in (0x1000, 0x1001, 0x1018)
                                  and not 0x2000 <= o[0] < 0x6000],
              "ManufacturerObjects": [o for o in objects if 0x2000 <= o[0] < 0x6000]}
    for group, objs in groups.items():
        out.append(f"[{group}]\nSupportedObjects={len(objs)}\n" +
                   "".join(f"{i}=0x{o[0]:04X}\n" for i, o in enumerate(objs, 1)))
        for index, name, subs, otype in objs:
            if otype == 7:
                _, _, dtype, access, default, pdo = subs[0]
                out.append(f"[{index:04X}]\nParameterName={name}\nObjectType=0x7\nDataType=0x{dtype:04X}\n"
                           f"AccessType={access}\nDefaultValue={default}\nPDOMapping={int(pdo)}\n")
                continue
            out.append(f"[{index:04X}]\nParameterName={name}\nObjectType=0x{otype:X}\nSubNumber={len(subs)}\n")
            for sub, sname, dtype, access, default, pdo in subs:
                out.append(f"[{index:04X}sub{sub:X}]\nParameterName={sname}\nObjectType=0x7\n"
                           f"DataType=0x{dtype:04X}\nAccessType={access}\nDefaultValue={default}\n"
                           f"PDOMapping={int(pdo)}\n")
    return "\n".join(out)


def main(argv: list[str]) -> int:
    out = Path(argv[0]) if argv else Path(__file__).resolve().parent.parent / "configs" / "eds"
    out.mkdir(parents=True, exist_ok=True)
    (out / "drive.eds").write_text(eds_text("drive.eds", "rig CiA 402 drive", drive_objects()), encoding="utf-8")
    (out / "encoder.eds").write_text(eds_text("encoder.eds", "rig CiA 406 encoder", encoder_objects()),
                                     encoding="utf-8")
    print(f"wrote {out / 'drive.eds'} and {out / 'encoder.eds'}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
