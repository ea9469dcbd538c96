"""The protocol test vectors (docs/protocol-vectors.json, written by
scripts/protocol_vectors.py) against the host codec, both device implementations on a real pty
(the Python emulator and the firmware's host build) and the C core itself (fw-vectors, the core
driven line by line with its own ticks): all 12 message types, damaged frames and the
state-machine transitions of docs/protocol.md section 8.1."""

from __future__ import annotations

import json
import os
import subprocess
import time
from pathlib import Path

import pytest
from cobs import cobs
from conftest import load_script
from test_device_conformance import ROOT, build_firmware
from test_emulator import Host

from ftsmc.envs.emulator import EmulatorOptions, EmulatorProcess
from ftsmc.envs.hardware.protocol import (
    MESSAGE_CLASSES,
    PROTOCOL_MAJOR,
    DeviceHeartbeat,
    DeviceState,
    Heartbeat,
    SequenceCounter,
    StateReport,
    crc32c,
    decode_frame,
    encode_frame,
    encode_payload,
)

VECTORS = json.loads((ROOT / "docs" / "protocol-vectors.json").read_text())
SESSION = VECTORS["session"]
CLASSES = {c.__name__: c for c in MESSAGE_CLASSES}
#: The core's test driver; scripts/firmware_coverage.py points this at a --coverage build.
FW_VECTORS = Path(os.environ.get("FTSMC_FW_VECTORS", ROOT / "firmware" / "build" / "fw-vectors"))


def _script():
    return load_script("protocol_vectors")


def test_the_vectors_file_is_what_the_script_writes_and_covers_every_type():
    assert _script().main(["--check"]) == 0, "run scripts/protocol_vectors.py"
    assert {v["message"] for v in VECTORS["frames"]} == set(CLASSES)
    assert len(VECTORS["bad_frames"]) >= 8 and len(VECTORS["transitions"]) >= 4


def test_the_protocol_document_carries_the_same_frames():
    block = (ROOT / "docs" / "protocol.md").read_text().split("## 12. Test vectors", 1)[1]
    assert _script().text_block() in block


@pytest.mark.parametrize("vector", VECTORS["frames"], ids=lambda v: v["message"])
def test_frames_against_the_host_codec(vector):
    message = CLASSES[vector["message"]](**vector["fields"])
    assert encode_payload(message).hex() == vector["payload"]
    assert encode_frame(message).hex() == vector["wire"]
    assert decode_frame(bytes.fromhex(vector["wire"])) == message
    assert crc32c(bytes.fromhex(vector["payload"])).to_bytes(4, "little").hex() == vector["crc"]


class Core:
    """fw-vectors: the C core with a fake HAL, one command line in, its effects out."""

    def __init__(self):
        if "FTSMC_FW_VECTORS" not in os.environ:
            build_firmware("host")
        self.proc = subprocess.Popen([str(FW_VECTORS)], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, text=True)
        self.now = 0
        self.timer: tuple[int, int] | None = None
        self.seq = SequenceCounter()
        self.read_effects()  # power-up: motor off

    def close(self):
        self.proc.stdin.close()
        self.proc.wait(10)

    def command(self, line: str) -> tuple[list[str], list[int]]:
        """Output lines before the ``state`` line, and that line's numbers."""
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()
        return self.read_effects(line)

    def read_effects(self, line: str = "") -> tuple[list[str], list[int]]:
        out = []
        while True:
            got = self.proc.stdout.readline().split()
            assert got, f"fw-vectors exited after {line!r}"
            if got[0] == "state":
                return out, [int(x) for x in got[1:]]
            if got[0] == "timer":
                first, period = int(got[1]), int(got[2])
                self.timer = (first, period) if period else None
            out.append(" ".join(got))

    def receive(self, wire: bytes) -> tuple[list, list[int]]:
        lines, state = self.command("rx " + wire.hex())
        return [decode_frame(bytes.fromhex(x.split()[1])) for x in lines if x.startswith("tx ")], \
            state

    def wait(self, ms: int) -> None:
        end = self.now + ms * 1000
        while self.timer is not None and self.timer[0] <= end:
            first, period = self.timer
            self.now = first
            self.command(f"tick {first} 0 0 0 0")
            if self.timer is not None and self.timer[0] == first:
                self.timer = (first + period, period)
        self.now = end


def test_frames_against_the_c_core():
    core = Core()
    try:
        for v in VECTORS["frames"]:
            lines, _ = core.command("crc " + v["payload"])
            assert lines == [f"crc {int.from_bytes(bytes.fromhex(v['crc']), 'little'):08x}"]
            lines, _ = core.command("cobs " + v["wire"][:-2])
            assert lines == ["cobs " + v["payload"] + v["crc"]], v["message"]
        # the COBS decoder's refusals (section 3.4 step 3)
        for bad in ("0905", "00", "0301"):
            assert core.command("cobs " + bad)[0] == ["cobs -1"]
    finally:
        core.close()


def step_frames(step: dict, seq: SequenceCounter) -> bytes:
    """The step's host frame (a message or a raw payload given a valid CRC) and a HEARTBEAT."""
    if "send" in step:
        name, fields = step["send"]
        out = encode_frame(CLASSES[name](seq.next(), **{"session": SESSION, **fields}))
    elif "raw" in step:
        raw = bytearray.fromhex(step["raw"])
        raw[1:3] = seq.next().to_bytes(2, "little")
        out = cobs.encode(bytes(raw) + crc32c(bytes(raw)).to_bytes(4, "little")) + b"\x00"
    else:
        out = b""
    return out + encode_frame(Heartbeat(seq.next(), session=SESSION))


def check_answers(answers: list, expect: list, what: str) -> None:
    # the driver's HEARTBEAT is answered too (DEVICE_HEARTBEAT, or a NACK with no session)
    got = [m for m in answers if not isinstance(m, (StateReport, DeviceHeartbeat))
           and getattr(m, "rejected_type", None) != Heartbeat.TYPE]
    assert len(got) == len(expect), (what, got)
    for m, (name, fields) in zip(got, expect, strict=True):
        assert type(m).__name__ == name, (what, m)
        assert {k: getattr(m, k) for k in fields} == fields, (what, m)


def beat_state(answers: list) -> tuple[str, int, int] | None:
    """``(state, fault_flags, switches)`` of the newest DEVICE_HEARTBEAT, None if none."""
    beats = [m for m in answers if isinstance(m, DeviceHeartbeat)]
    if not beats:
        return None
    return DeviceState(beats[-1].device_state).name, beats[-1].fault_flags, beats[-1].switches


def expected_beat(step: dict) -> tuple[str, int, int]:
    return step["state"], step["faults"], step["switches"]


def run_on_core(steps: list[dict], core: Core) -> None:
    for i, step in enumerate(steps):
        if "wait_ms" in step:
            core.wait(step["wait_ms"])
        answers, state = core.receive(step_frames(step, core.seq))
        check_answers(answers, step["expect"], f"step {i}")
        assert (DeviceState(state[0]).name, state[1]) == (step["state"], step["faults"]), \
            f"step {i}"
        if beat_state(answers) is not None:  # else no session: the driver's beat was NACKed
            assert beat_state(answers) == expected_beat(step), f"step {i}"


@pytest.mark.parametrize("transition", VECTORS["transitions"], ids=lambda t: t["name"][:40])
def test_transitions_on_the_c_core(transition):
    core = Core()
    try:
        run_on_core(transition["steps"], core)
    finally:
        core.close()


def test_bad_frames_on_the_c_core():
    core = Core()
    try:
        run_on_core(VECTORS["transitions"][1]["steps"][:1], core)  # HELLO: a session is open
        for v in VECTORS["bad_frames"]:
            before = core.command("clock 0 0 0")[1][2]
            answers, state = core.receive(bytes.fromhex(v["wire"]))
            check_answers(answers, v["expect"], v["name"])
            assert state[2] - before == v["rx_errors"], v["name"]
    finally:
        core.close()


class PtyDriver:
    """A device on a pty: each step's frames in one write, then the answers up to the
    HEARTBEAT's DEVICE_HEARTBEAT (or its NACK), which says the state."""

    def __init__(self, link: str):
        self.host = Host(link, session=SESSION)

    def step(self, step: dict) -> list:
        if "wait_ms" in step:
            time.sleep(step["wait_ms"] * 1e-3)
        frames = step_frames(step, self.host.seq)
        beat_seq = self.host.seq.peek() - 1
        self.host.answers.clear()
        self.host.t.send_frame(frames)
        deadline = time.monotonic() + 5.0  # a bound for a loaded machine, not a figure
        while time.monotonic() < deadline:
            self.host.pump(0.02)
            for m in self.host.answers:
                if getattr(m, "echo_seq", None) == beat_seq or \
                        getattr(m, "rejected_seq", None) == beat_seq:
                    return list(self.host.answers)
        raise AssertionError(f"no answer to the heartbeat after {step}")


NONCE_ZERO_HELLO = f"010000{PROTOCOL_MAJOR:02x}0000000000"  # HELLO seq 0, this major, nonce 0


def reset(driver: PtyDriver) -> None:
    """Back to power-up as far as the host can: faults cleared, any stop ended, no session."""
    driver.step({"send": ["Hello", {}]})
    driver.step({"wait_ms": 150, "send": ["ClearFault", {"fault_mask": 0xFFFF}]})
    driver.step({"raw": NONCE_ZERO_HELLO})


@pytest.mark.realtime  # wall-clock device ticks: run alone (serial)
@pytest.mark.parametrize("device", ["python", "firmware-host"])
def test_transitions_and_bad_frames_on_both_devices(tmp_path, device):
    """Every transition and bad frame of the vectors on a device on a pty, in real time.

    The sequence runs on a fresh device up to three times: in real time, a machine loaded by
    other jobs can run a device's timer (the firmware host's is another process) late enough to
    trip its 100 ms watchdog or miss a report wait; a protocol error fails all three alike.
    """
    if device != "python":
        build_firmware("host")
    failures = []
    for attempt in range(3):
        try:
            _vectors_on_a_device(tmp_path / f"try{attempt}", device)
            return
        except AssertionError as exc:
            failures.append(f"try {attempt + 1}: {exc}".splitlines()[0])
    raise AssertionError("; ".join(failures))


def _vectors_on_a_device(folder: Path, device: str) -> None:
    folder.mkdir()
    with EmulatorProcess(folder / "rig", EmulatorOptions(device=device)) as emu:
        for t in VECTORS["transitions"]:
            driver = PtyDriver(emu.link)
            try:
                reset(driver)
                for i, step in enumerate(t["steps"]):
                    answers = driver.step(step)
                    # the longest brake time-out is 3 s of device time; a loaded machine may
                    # run the device's ticks late, so the bound is wider (not a figure)
                    deadline = time.monotonic() + 10.0
                    while "wait_ms" in step and time.monotonic() < deadline and \
                            beat_state(answers) != expected_beat(step):
                        # a loaded machine may run the device's due ticks after the host's
                        # next frame (the firmware's timer is another process): ask again
                        answers = driver.step({})
                    check_answers(answers, step["expect"], f"{t['name']}: step {i}")
                    if beat_state(answers) is not None:  # else no session: beat NACKed
                        assert beat_state(answers) == expected_beat(step), \
                            f"{t['name']}: step {i}"
            finally:
                driver.host.close()
        driver = PtyDriver(emu.link)
        try:
            hello, configure = (VECTORS["transitions"][1]["steps"][i] for i in (0, 5))
            deadline = time.monotonic() + 10.0  # a loaded machine may still be braking
            while True:  # HELLO, CONFIGURE: reports flow once the device is DISARMED
                reset(driver)
                driver.step(hello)
                state = beat_state(driver.step(configure))
                if (state is not None and state[0] == "DISARMED") or \
                        time.monotonic() > deadline:
                    break
                time.sleep(0.2)
            for v in VECTORS["bad_frames"]:
                driver.host.t.send_frame(bytes.fromhex(v["wire"]))
                check_answers(driver.step({}), v["expect"], v["name"])
            expected = sum(v["rx_errors"] for v in VECTORS["bad_frames"])
            assert driver.host.next_report(timeout_s=5.0).rx_errors == expected
        finally:
            driver.host.close()
