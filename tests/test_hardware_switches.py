"""The host's view of the end-stop switches (protocol 3.0), on both device implementations:
the adapter reads them live in every state (DEVICE_HEARTBEAT carries them), and a switch pressed
while armed is the device's stop, which the host reports as the run's cause.

The emulated rig's switches sit at 0.05 m while the calibration says 0.47 m: the host's soft
rail limit and the device's position limit (both derived from the calibration) leave the cart
room to reach the switch, the case a wrongly placed or mis-calibrated switch makes on a rig."""

from __future__ import annotations

import numpy as np
import pytest
from test_device_conformance import DEVICES, build_firmware

import ftsmc.envs
from ftsmc.envs.emulator import EmulatorOptions, EmulatorProcess
from ftsmc.envs.hardware import AdapterState, DeviceFaultError
from ftsmc.envs.hardware.protocol import FaultFlag, Switch
from ftsmc.envs.hardware.session import switch_names

SWITCH_M = 0.05


@pytest.fixture(params=DEVICES)
def pushed_rig(request, tmp_path):
    """An adapter armed on a rig whose +x switch is at SWITCH_M, pushed with 5 N until the run
    stops; yields ``(env, last time step)``."""
    if request.param != "python":
        build_firmware("host")
    calibration = EmulatorOptions().calibration_dict()  # end stops at 0.47 m
    emu = EmulatorProcess(tmp_path / "rig", EmulatorOptions(device=request.param, lockstep=True,
                                                             end_stop_m=SWITCH_M))
    emu.start()
    env = ftsmc.envs.make("hardware", port=emu.link, calibration=calibration, arm=True,
                          initial="current", rest_hold_s=0.05, link_timeout_s=5.0)
    try:
        assert env.read_switches() == []  # connected, not armed: from a DEVICE_HEARTBEAT
        env.reset()
        assert env.read_switches() == []  # armed, from the newest report: the cart is at 0
        ts = env.step(np.array([5.0]))
        for _ in range(3000):  # 5 N reaches 0.05 m in well under 0.5 s
            if ts.last():
                break
            ts = env.step(np.array([5.0]))
        yield env, ts
    finally:
        env.close()
        emu.stop()


@pytest.mark.realtime  # wall-clock device ticks: run alone (serial)
def test_a_switch_pressed_while_armed_is_reported_and_read_back(pushed_rig):
    env, ts = pushed_rig
    assert ts.last() and env.stop_reason == "device fault: END_STOP_POS"
    assert isinstance(env.stop_error, DeviceFaultError)
    assert env.state is AdapterState.FAULT and env.fault_flags & FaultFlag.END_STOP_POS
    # disarmed now: the adapter asks the device (HEARTBEAT); the cart coasted to rest beyond
    # the switch, so it still reads pressed, and the device keeps the fault (cause present)
    assert env.read_switches() == ["END_STOP_POS"]
    beat = env.session.heartbeat()
    assert (beat.fault_flags, beat.switches) == (int(FaultFlag.END_STOP_POS), 0b10)


def test_switch_names_name_every_bit_and_a_reserved_one():
    assert switch_names(0) == []
    assert switch_names(int(Switch.END_STOP_NEG | Switch.ESTOP)) == ["END_STOP_NEG", "ESTOP"]
    assert switch_names(0x22) == ["END_STOP_POS", "reserved 0x20"]
