"""Write docs/protocol-vectors.json, the protocol 3.0 test vectors, from the host codec.

    python scripts/protocol_vectors.py            # write docs/protocol-vectors.json
    python scripts/protocol_vectors.py --text     # print the section 12 block of docs/protocol.md
    python scripts/protocol_vectors.py --check    # exit 1 if the file differs from what it writes

Three parts, each checked by tests/test_protocol_vectors.py against the host codec, the Python
emulator and the C firmware core (firmware/build/fw-vectors):

* ``frames``: one or more frames of each of the 12 message types (fields, payload, CRC, wire);
* ``bad_frames``: damaged host frames, each sent in an open session, with what the device must
  do (``rx_errors`` increment, the NACK or no answer, never acting on it);
* ``transitions``: state-machine sequences from power-up: each step sends one host message
  (``send``: type and fields; seq and session are the driver's), a raw payload (``raw``: framed
  with a valid CRC; for values the host codec refuses) or waits (``wait_ms``, the device ticking
  with the cart at rest), lists the answers expected (type and the fields given) and the
  ``state``, ``faults`` and ``switches`` the device then reports (read with a HEARTBEAT the
  driver adds; the cart rests between the end-stops, so ``switches`` is 0).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import struct
import sys
from pathlib import Path

from cobs import cobs

from ftsmc.envs.hardware.protocol import (
    MESSAGE_CLASSES,
    PROTOCOL_MAJOR,
    PROTOCOL_MINOR,
    Ack,
    Arm,
    ClearFault,
    Configure,
    DeviceHeartbeat,
    DeviceInfo,
    Disarm,
    ForceCommand,
    Heartbeat,
    Hello,
    Nack,
    StateReport,
    crc32c,
    encode_frame,
    encode_payload,
)

OUT = Path(__file__).resolve().parents[1] / "docs" / "protocol-vectors.json"
SESSION = 0x12345678
CONFIGURE = dict(control_period_us=1000, watchdog_timeout_us=100000, command_limit=26214,
                 pole_counts_per_rev=4096, cart_counts_per_rev=2048,
                 position_min_counts=-15320, position_max_counts=15320, brake_command=26214,
                 brake_decel_counts_s2=217300, stuck_window_us=250000, stuck_command=5243)

FRAMES = [
    Hello(0, session=SESSION),
    Configure(2, **CONFIGURE, session=SESSION),
    Arm(3, session=SESSION),
    Disarm(2, session=SESSION),
    ForceCommand(1, 1000, session=SESSION),
    ForceCommand(65535, -32767, session=SESSION),
    Heartbeat(7, session=SESSION),
    ClearFault(8, 0xFFFF, session=SESSION),
    DeviceInfo(0, 0, PROTOCOL_MAJOR, PROTOCOL_MINOR, 0, 1, 0, 0xE0E0E001, 0x5EED0001, 4096, 2048,
               SESSION),
    Ack(1, 0x02, 2),
    Nack(3, 5, 9, 12, 0),
    StateReport(258, 1_000_000, -4, 2048, -26214, 1, 1, 0, 3, 0, 2),
    DeviceHeartbeat(4, 7, 123_456_789, 1, 0x0100, 0x02),  # DISARMED on the +x end-stop
]


def frame_vector(m) -> dict:
    payload = encode_payload(m)
    fields = {f.name: getattr(m, f.name) for f in dataclasses.fields(m)}
    return {"message": type(m).__name__, "fields": fields, "payload": payload.hex(),
            "crc": struct.pack("<I", crc32c(payload)).hex(), "wire": encode_frame(m).hex()}


def valid_wire(payload: bytes) -> bytes:
    return cobs.encode(payload + struct.pack("<I", crc32c(payload))) + b"\x00"


def bad_frames() -> list[dict]:
    good = encode_payload(ForceCommand(40, 5000, session=SESSION))
    flipped = bytearray(good + struct.pack("<I", crc32c(good)))
    flipped[4] ^= 0x10
    nack = lambda code, detail: [["Nack", {"rejected_type": 5, "error": code, "detail": detail}]]  # noqa: E731
    cases = [
        ("one bit flipped (CRC)", cobs.encode(bytes(flipped)) + b"\x00", []),
        ("shorter than 7 bytes", cobs.encode(good[:2] + b"\x01\x02") + b"\x00", []),
        ("truncated by one byte", valid_wire(good[:-1]), nack(2, 12)),
        ("extended by one byte", valid_wire(good + b"\x07"), nack(2, 14)),
        ("unknown host type 0x55", valid_wire(b"\x55" + good[1:]),
         [["Nack", {"rejected_type": 0x55, "error": 1, "detail": 0}]]),
        ("a device type (an echo)", valid_wire(b"\x84" + good[1:]), []),
        ("invalid COBS", bytes.fromhex("09050100"), []),
        ("a run of 80 bytes without delimiter", b"\x41" * 80 + b"\x00", []),
        ("a code byte past the end", bytes.fromhex("0505010200"), []),
    ]
    return [{"name": n, "wire": w.hex(), "rx_errors": 1, "expect": e} for n, w, e in cases]


def _send(name: str, **fields) -> dict:
    return {"send": [name, fields]}


def _step(what: dict, expect: list, state: str, faults: int = 0, switches: int = 0) -> dict:
    return {**what, "expect": expect, "state": state, "faults": faults, "switches": switches}


def _nack(rejected: int, error: int, detail: int) -> list:
    return [["Nack", {"rejected_type": rejected, "error": error, "detail": detail}]]


def _ack(acked: int) -> list:
    return [["Ack", {"acked_type": acked}]]


#: A HELLO of the previous major (a 2.0 host): refused, the detail names the device's version.
HELLO_RAW_OLD_MAJOR = struct.pack("<BHBBI", 0x01, 0, PROTOCOL_MAJOR - 1, 0, SESSION).hex()
HELLO_RAW_NONCE_0 = struct.pack("<BHBBI", 0x01, 0, PROTOCOL_MAJOR, 0, 0).hex()
FORCE_RAW_MIN = struct.pack("<BHhI", 0x05, 0, -32768, SESSION).hex()


def transitions() -> list[dict]:
    hello = _step(_send("Hello"), [["DeviceInfo", {"protocol_major": PROTOCOL_MAJOR,
                                                   "session": SESSION}]], "UNCONFIGURED")
    configure = _step(_send("Configure", **CONFIGURE), _ack(2), "DISARMED")
    arm = _step(_send("Arm"), _ack(3), "ARMED")
    return [
        {"name": "before a session: everything but HELLO is foreign; HELLO checks", "steps": [
            _step(_send("Configure", **CONFIGURE), _nack(2, 12, 0), "UNCONFIGURED"),
            _step(_send("Arm"), _nack(3, 12, 0), "UNCONFIGURED"),
            _step({"raw": HELLO_RAW_OLD_MAJOR},
                  _nack(1, 4, PROTOCOL_MAJOR + 256 * PROTOCOL_MINOR), "UNCONFIGURED"),
            _step({"raw": HELLO_RAW_NONCE_0}, _nack(1, 12, 0), "UNCONFIGURED"),
            hello]},
        {"name": "UNCONFIGURED and DISARMED refusals", "steps": [
            hello,
            _step(_send("Arm"), _nack(3, 3, 0), "UNCONFIGURED"),
            _step(_send("ForceCommand", motor_command=100), _nack(5, 5, 0), "UNCONFIGURED"),
            _step(_send("Disarm"), _ack(4), "UNCONFIGURED"),
            _step(_send("ClearFault", fault_mask=0xFFFF), _ack(7), "UNCONFIGURED"),
            configure,
            _step(_send("ForceCommand", motor_command=100), _nack(5, 5, 1), "DISARMED"),
            _step(_send("Configure", **{**CONFIGURE, "command_limit": 30000}), _nack(2, 7, 3),
                  "DISARMED"),
            _step(_send("Configure", **{**CONFIGURE, "cart_counts_per_rev": 1000}),
                  _nack(2, 8, 2048), "DISARMED")]},
        {"name": "ARMED, a command out of range, its braking stop, FAULT_LATCHED, clear", "steps": [
            hello, configure, arm,
            _step(_send("ForceCommand", motor_command=1000), [], "ARMED"),
            _step(_send("Arm"), _nack(3, 3, 2), "ARMED"),
            _step(_send("Configure", **CONFIGURE), _nack(2, 3, 2), "ARMED"),
            _step(_send("ForceCommand", motor_command=26215), _nack(5, 6, 26214), "STOPPING", 8),
            _step(_send("ForceCommand", motor_command=0), _nack(5, 5, 3), "STOPPING", 8),
            _step(_send("Arm"), _nack(3, 3, 3), "STOPPING", 8),
            _step({"wait_ms": 100}, [], "DISARMED", 8),
            _step(_send("Arm"), _nack(3, 9, 8), "DISARMED", 8),
            _step(_send("ClearFault", fault_mask=0x0001), _ack(7), "DISARMED", 8),
            _step(_send("ClearFault", fault_mask=0xFFFF), _ack(7), "DISARMED"),
            arm,
            _step({"raw": FORCE_RAW_MIN}, _nack(5, 6, 26214), "STOPPING", 8)]},
        {"name": "DISARM and HELLO while ARMED brake; a foreign frame is never acted on",
         "steps": [
            hello, configure, arm,
            _step(_send("ForceCommand", motor_command=500, session=SESSION + 1),
                  _nack(5, 12, 0), "ARMED"),
            _step(_send("Disarm"), _ack(4), "STOPPING"),
            _step({"wait_ms": 100}, [], "DISARMED"),
            arm,
            _step(_send("Hello"), [["DeviceInfo", {"session": SESSION}]], "STOPPING"),
            _step({"wait_ms": 100}, [], "UNCONFIGURED")]},
    ]


def vectors() -> dict:
    assert {type(m) for m in FRAMES} == set(MESSAGE_CLASSES)
    return {"protocol": f"{PROTOCOL_MAJOR}.{PROTOCOL_MINOR}", "session": SESSION,
            "frames": [frame_vector(m) for m in FRAMES],
            "bad_frames": bad_frames(), "transitions": transitions()}


def text_block() -> str:
    lines = ["crc32c 313233343536373839 = e3069283", ""]
    for v in vectors()["frames"]:
        fields = " ".join(f"{k}={int(x)}" for k, x in v["fields"].items())
        spaced = lambda h: " ".join(h[i:i + 2] for i in range(0, len(h), 2))  # noqa: E731
        lines += [f"{v['message']} {fields}", f"  payload {spaced(v['payload'])}",
                  f"  crc     {spaced(v['crc'])}", f"  wire    {spaced(v['wire'])}", ""]
    return "\n".join(lines).rstrip() + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--text", action="store_true", help="print the docs/protocol.md block")
    parser.add_argument("--check", action="store_true", help="compare with the file")
    args = parser.parse_args(argv)
    text = json.dumps(vectors(), indent=1) + "\n"
    if args.text:
        print(text_block(), end="")
    elif args.check:
        return 0 if OUT.read_text() == text else 1
    else:
        OUT.write_text(text)
        print(f"wrote {OUT}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
