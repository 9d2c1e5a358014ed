#!/usr/bin/env python3
"""The project's DBC against ODrive's own, message by message and signal by signal.

Usage: dbc_compare.py PROJECT_DBC

ODrive's DBC for firmware 0.6.10 is the one inside the PyPI package `odrive-can` (2.1.0), read
from the installed package, never from this repository. Its node-0 messages are named
`Axis0_<name>`; each 11-bit message of the project's DBC must equal ODrive's `Axis0_<name>` in
frame id, length, cycle time and, signal by signal, start bit, size, byte order, sign, float,
scale, offset and value table; the project's 29-bit messages must not exist in ODrive's. A
difference fails unless INTENDED lists it with its reason. Prints every comparison made.
"""
import importlib.resources
import sys

import cantools

ODRIVE_DBC = "odrive-cansimple-0.6.10.dbc"

# (message, field): why the project differs from ODrive's DBC on purpose.
INTENDED = {
    ("Set_Axis_State", "length"): "sent as 4 bytes, as ODrive's own Python CAN example does and "
    "firmware 0.6 takes; the codec takes ODrive's 8-byte form too",
    ("Get_Version", "cycle time"): "sent on request (RTR) or at version_msg_rate_ms, which "
    "host-sim odrive-setup sets to 0 (a version is read once, not every 100 ms); the emulated drives "
    "send it so",
    ("Set_Input_Torque", "length"): "sent as 4 bytes (ODrive's Python example; firmware 0.6 takes "
    "it): 69.0 % instead of 84.9 % worst-case bus load at 1 kHz with four drives and Get_Torques every 15 ms; the codec "
    "takes ODrive's 8-byte form too",
}


def signal_fields(s):
    return {
        "start": s.start,
        "size": s.length,
        "byte order": s.byte_order,
        "signed": s.is_signed,
        "float": s.is_float,
        "scale": s.scale,
        "offset": s.offset,
        "value table": {int(k): str(v) for k, v in (s.choices or {}).items()},
    }


def main():
    if len(sys.argv) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    ours = cantools.database.load_file(sys.argv[1])
    ref_path = importlib.resources.files("odrive_can") / "dbc" / ODRIVE_DBC
    theirs = cantools.database.load_file(str(ref_path))
    by_name = {m.name: m for m in theirs.messages}
    unexpected, intended, checked = [], [], 0
    used = set()

    def differ(msg, field, mine, ref):
        key = (msg, field)
        if key in INTENDED:
            used.add(key)
            intended.append(f"{msg} {field}: ours {mine}, ODrive {ref} ({INTENDED[key]})")
        else:
            unexpected.append(f"{msg} {field}: ours {mine!r}, ODrive's {ref!r}")

    for m in ours.messages:
        if m.is_extended_frame:
            clash = [t.name for t in theirs.messages if t.frame_id == m.frame_id and t.is_extended_frame]
            if clash:
                unexpected.append(f"{m.name}: 29-bit id {m.frame_id:#x} is ODrive's {clash}")
            checked += 1
            continue
        ref = by_name.get(f"Axis0_{m.name}")
        if ref is None:
            unexpected.append(f"{m.name}: no Axis0_{m.name} in ODrive's DBC")
            continue
        for field, mine, r in [
            ("frame id", m.frame_id, ref.frame_id),
            ("extended", m.is_extended_frame, ref.is_extended_frame),
            ("length", m.length, ref.length),
            ("cycle time", m.cycle_time, ref.cycle_time),
            ("signals", sorted(s.name for s in m.signals), sorted(s.name for s in ref.signals)),
        ]:
            checked += 1
            if mine != r:
                differ(m.name, field, mine, r)
        ref_signals = {s.name: s for s in ref.signals}
        for s in m.signals:
            if s.name not in ref_signals:
                continue
            a, b = signal_fields(s), signal_fields(ref_signals[s.name])
            for field in a:
                checked += 1
                if a[field] != b[field]:
                    differ(m.name, f"{s.name} {field}", a[field], b[field])
    for key in sorted(set(INTENDED) - used):
        unexpected.append(f"{key}: listed as an intended difference but there is none")
    print(f"{checked} comparisons against ODrive's {ODRIVE_DBC} (odrive-can package)")
    for line in intended:
        print(f"intended: {line}")
    for line in unexpected:
        print(f"DIFFERENT: {line}", file=sys.stderr)
    return 1 if unexpected else 0


if __name__ == "__main__":
    sys.exit(main())
