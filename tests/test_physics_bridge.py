"""The firmware's physics bridge (``envs/emulator/bridge.py``) on its own: the test plays the
firmware's side of the HAL stream (a real socketpair, the records ``firmware/sim/bridge.c``
writes) and owns the bridge's clock, so a late loop (several ticks due at once, as on a loaded
machine) is played exactly instead of hoped for.
"""

from __future__ import annotations

import os
import socket
import struct

import pytest

from ftsmc.envs.emulator import EmulatorOptions
from ftsmc.envs.emulator.bridge import PhysicsBridge
from ftsmc.envs.hardware.protocol import DeviceState

_STATUS_COMMAND = 2  # firmware/hal.h HAL_STATUS_COMMAND: the status of an accepted command
_SIZES = {b"I": 16, b"S": 14, b"d": 6}  # the bridge's records: identity, full and compact sample


class FakeClock:
    """The bridge's ``clock``: seconds, set by the test."""

    def __init__(self) -> None:
        self.s = 0.0

    def __call__(self) -> float:
        return self.s


class Firmware:
    """The firmware's end of the HAL stream: sends its records, reads the bridge's ticks."""

    def __init__(self, end: socket.socket) -> None:
        self.end = end
        self.sample_us = 0
        self.ticks_us: list[int] = []

    def tick_grid(self, first_us: int, period_us: int) -> None:
        self.end.sendall(struct.pack("<cQI", b"T", first_us, period_us))

    def status(self, state: DeviceState, why: int = 0, sample_us: int | None = None) -> None:
        """A status record stamped, as the firmware's is, with the last sample it saw
        (``sample_us``: one it will have seen when the bridge reads the record)."""
        stamp = self.sample_us if sample_us is None else sample_us
        self.end.sendall(struct.pack("<cBHHBI", b"D", int(state), 0, 0, why,
                                     stamp & 0xFFFF_FFFF))

    def command(self, command: int) -> None:
        self.end.sendall(struct.pack("<ch", b"M", command))
        self.status(DeviceState.ARMED, why=_STATUS_COMMAND)

    def read(self) -> None:
        """Every record the bridge has written; the tick samples' times [us] appended."""
        data = b""
        while True:
            try:
                data += self.end.recv(65536)
            except BlockingIOError:
                break
        i = 0
        while i < len(data):
            kind = data[i:i + 1]
            record = data[i:i + _SIZES[kind]]
            i += len(record)
            if kind == b"I":
                continue
            if kind == b"S":
                t_us, bits = struct.unpack_from("<I", record, 1)[0], record[13]
            else:
                t_us, bits = self.sample_us + struct.unpack_from("<H", record, 3)[0], record[5]
            self.sample_us = t_us
            if bits & 0x80:
                self.ticks_us.append(t_us)


@pytest.fixture
def rig():
    ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
    theirs.setblocking(False)
    clock = FakeClock()
    bridge = PhysicsBridge(EmulatorOptions(device="firmware-host", lockstep=True),
                           os.dup(ours.fileno()), clock=clock)
    ours.close()
    try:
        yield bridge, Firmware(theirs), clock
    finally:
        bridge.close()
        os.close(bridge.fd)
        theirs.close()


def test_a_late_loop_runs_no_armed_tick_before_the_firmware_has_its_command(rig):
    """The ARM is answered after the tick at 1000 us while the ticks up to 3000 us are already
    due (the loop was late). The firmware is armed for the tick at 2000 us: the bridge sends it
    and then waits, whatever the wall clock says, until the firmware has taken a command. (It
    used to run every due tick, then one more, so the firmware reported three armed ticks for
    one command: the conformance test's 603 reports against the emulator's 601.)"""
    bridge, firmware, clock = rig
    firmware.tick_grid(first_us=1000, period_us=1000)
    bridge.step(max_wait_s=0)  # reads the grid
    firmware.read()
    assert (bridge.next_tick_us, firmware.ticks_us) == (1000, [])

    clock.s = 3.5e-3  # three ticks due at once
    # read after the first of them, when the firmware has seen its sample
    firmware.status(DeviceState.ARMED, sample_us=1000)
    bridge.step(max_wait_s=0)
    for _ in range(3):
        clock.s += 0.1  # the wall clock runs on; the device clock stands
        bridge.step(max_wait_s=0)
    firmware.read()
    assert firmware.ticks_us == [1000, 2000]  # the first armed tick, then nothing

    firmware.command(5000)
    for _ in range(3):
        clock.s += 0.1
        bridge.step(max_wait_s=0)
    firmware.read()
    assert firmware.ticks_us == [1000, 2000, 3000]  # one command, one tick
    assert (bridge.applied_command, bridge.counters["commands_applied"]) == (5000, 1)


def test_a_command_taken_before_the_bridge_reads_again_is_not_lost(rig):
    """The bridge is descheduled between sending an armed tick and reading: in that gap the
    firmware reports, the host answers and the firmware takes the command, so the status of
    that command comes in the read right after the tick. The bridge must count it and run the
    next tick (it used to set "awaiting a command" after that read and wait for ever)."""
    bridge, firmware, clock = rig
    firmware.tick_grid(first_us=1000, period_us=1000)
    bridge.step(max_wait_s=0)
    clock.s = 1.2e-3
    bridge.step(max_wait_s=0)  # the tick at 1000 us, disarmed
    firmware.read()
    firmware.status(DeviceState.ARMED)  # armed after that sample: the first armed tick is 2000
    bridge.step(max_wait_s=0)
    firmware.read()
    assert firmware.ticks_us == [1000]

    firmware.command(-3000)  # in the socket before the bridge sends the tick it answers
    bridge.step(max_wait_s=0)  # sends 2000 and reads the answer in the same call
    for _ in range(3):
        clock.s += 0.1
        bridge.step(max_wait_s=0)
    firmware.read()
    assert firmware.ticks_us == [1000, 2000, 3000]
    assert (bridge.applied_command, bridge.counters["commands_applied"]) == (-3000, 1)
