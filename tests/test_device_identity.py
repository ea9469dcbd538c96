"""Which device, which session, which link, and a confirmed stop (issue: safe next to a person).

Against the real emulator over real ptys: an armed run needs the calibration's ``device.id``
(the one ``ftsmc rig status`` reads); frames of another session (a third process writing valid
frames with its own nonce) are dropped by the device, counted in every report and stop an armed
run; a symlink that no longer leads to the device that made it is refused before anything is
opened; DISARM is confirmed (ACK, then a report no longer ARMED) or sent again until the link
time-out, then the link is lost.
"""

from __future__ import annotations

import math
import os
import re
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

import ftsmc.envs
from ftsmc.cli import main as cli
from ftsmc.envs.emulator import EmulatorOptions, EmulatorProcess
from ftsmc.envs.hardware import AdapterState, ForeignFramesError, HandshakeError, LinkLostError
from ftsmc.envs.hardware.protocol import Disarm
from ftsmc.envs.hardware.session import ANSWER_TIMEOUT_S
from ftsmc.errors import ConfigError


@pytest.fixture
def rig(tmp_path, request):
    """``(emulator, make)``: a lockstep emulator child process (options by indirect
    parametrisation) and ``make(**options)`` for adapters on it with its calibration."""
    param = {"lockstep": True, **getattr(request, "param", {})}
    emu = EmulatorProcess(tmp_path / "rig", EmulatorOptions(**param))
    emu.start()
    made = []

    def make(**options):
        options.setdefault("calibration", emu.options.calibration_dict())
        options.setdefault("arm", True)
        options.setdefault("initial", "current")
        options.setdefault("link_timeout_s", 5.0)  # lockstep: only a host stall to outlast
        env = ftsmc.envs.make("hardware", port=emu.link, **options)
        made.append(env)
        return env

    try:
        yield emu, make
    finally:
        for env in made:
            env.close()
        if emu.process is not None and emu.process.poll() is None:
            os.kill(emu.pid, signal.SIGCONT)  # a test may have stopped it
        emu.stop()


def host_frames(emu: EmulatorProcess) -> list[tuple]:
    """``(type, command)`` of every host frame the device acted on (stops the emulator)."""
    emu.stop()
    return [(r["type"], r.get("command")) for r in emu.records() if r["ev"] == "rx"]


WRITER = textwrap.dedent("""
    import sys
    from ftsmc.envs.hardware.protocol import ForceCommand
    from ftsmc.envs.hardware.transport import SerialTransport
    port, nonce, count = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    # Another process on the same link: it does not lock the port and must not flush the
    # host's input; every frame is valid (COBS, CRC, length), only its session is not the host's.
    with SerialTransport(port, exclusive=False, resync_on_open=False) as t:
        for k in range(count):
            t.send(ForceCommand(100 + k, 12345, session=nonce))
""")


def write_foreign(port: str, nonce: int, count: int) -> None:
    """``count`` valid FORCE_COMMANDs (motor command 12345) with session ``nonce``, written by
    a third process."""
    subprocess.run([sys.executable, "-c", WRITER, port, str(nonce), str(count)], check=True,
                   timeout=120)


# -- (a) the device id ------------------------------------------------------------------------


def test_an_armed_run_needs_the_calibrated_device_id():
    cal = EmulatorOptions().calibration_dict()
    del cal["device"]
    with pytest.raises(ConfigError, match=r"^calibration.device.id must satisfy given when "
                                          r"arm=True \(an armed run drives only the rig whose "
                                          r"DEVICE_INFO device_id it names\), got None$"):
        ftsmc.envs.make("hardware", port="/nonexistent/port", arm=True, calibration=cal)
    # a shadow run may connect to any rig: the error is then the missing port's
    with pytest.raises(HandshakeError, match=r"cannot open '/nonexistent/port'"):
        ftsmc.envs.make("hardware", port="/nonexistent/port", calibration=cal)


@pytest.mark.parametrize("rig", [{"device_id": 0xABCD1234}], indirect=True)
def test_the_id_rig_status_reads_is_the_one_an_armed_run_needs(rig, capsys):
    emu, make = rig
    assert cli.main(["rig", "status", "--port", emu.link]) == 0
    assert "device    id 0xabcd1234," in capsys.readouterr().out
    with pytest.raises(HandshakeError, match=r"device_id 0xabcd1234 is not the calibrated rig "
                                             r"0x5eed0001"):
        make(calibration=EmulatorOptions().calibration_dict())  # the reference rig's id
    env = make(calibration=emu.options.calibration_dict(device__id=0xABCD1234))
    assert env.device_info.device_id == 0xABCD1234
    env.reset()
    assert env.state is AdapterState.RUNNING and env.step(np.array([1.0])).mid()
    env.close()
    frames = host_frames(emu)
    assert frames.count(("ARM", None)) == 1  # only the run with the right id armed


# -- (b) the session nonce --------------------------------------------------------------------


def test_frames_of_another_session_stop_an_armed_run(rig, capfd):
    emu, make = rig
    env = make()
    env.reset()
    for _ in range(10):
        assert env.step(np.array([1.0])).mid()
    nonce = (env.session.nonce % 0xFFFFFFFF) + 1  # any other session
    write_foreign(emu.link, nonce, 3)
    ts = env.step(np.array([1.0]))  # its report counts the frames that came before it
    assert ts.last() and ts.discount == 0.0
    assert isinstance(env.stop_error, ForeignFramesError)
    assert env.stop_reason == (f"link shared: the device dropped 3 frames of another session "
                               f"during the run: another process writes to {emu.link!r} (and may "
                               f"read its reports)")
    assert env.state is AdapterState.FAULT and env.stop_reason in env.faults
    stats = env.run_statistics()
    assert stats["hw_foreign_frames"] == 3 and env.session.foreign_frames == 3
    assert stats["hw_disarm_confirmed"] == 1  # the motor was stopped, and confirmed
    err = capfd.readouterr().err.strip().splitlines()
    assert err == [f"ftsmc: the device on {emu.link!r} dropped 3 frames of another session: "
                   "another process writes to this link"]
    env.close()
    frames = host_frames(emu)
    foreign = [r for r in emu.records() if r["ev"] == "foreign_frame"]
    assert [r["session"] for r in foreign] == [nonce] * 3
    assert ("FORCE_COMMAND", 12345) not in frames  # never acted on
    assert frames[-2:] == [("FORCE_COMMAND", 0), ("DISARM", None)]


def test_frames_of_an_earlier_session_are_counted_and_said_once_in_a_shadow_run(rig, capfd):
    emu, make = rig
    first = make(arm=False)
    earlier = first.session.nonce
    first.close()
    # A new HELLO: a new nonce, the device counts from 0. The device streams on its own clock
    # while the writer starts (a Python process: ~0.5 s): the deadline budget is opened wide.
    env = make(arm=False, deadline_missed_max=10**6, deadline_late_max_fraction=1.0)
    assert env.session.nonce != earlier
    with pytest.warns(UserWarning, match="shadow run"):
        env.reset()

    def step_until(count: int) -> None:
        for _ in range(5000):  # the device streams on its own clock: a few reports at most
            assert env.step(np.zeros(1)).mid(), env.stop_reason
            if env.session.foreign_frames >= count:
                return
        raise AssertionError(f"foreign frames {env.session.foreign_frames}, not {count}")

    write_foreign(emu.link, earlier, 2)
    step_until(2)
    write_foreign(emu.link, earlier, 3)
    step_until(5)
    assert env.step(np.zeros(1)).mid()  # a shadow run drives nothing: it goes on
    assert env.session.foreign_frames == 5 and env.run_statistics()["hw_foreign_frames"] == 5
    lines = [line for line in capfd.readouterr().err.splitlines() if line.startswith("ftsmc:")]
    # one line, at the first report that counted any (a report may fall between two frames)
    assert len(lines) == 1, lines
    assert re.fullmatch(rf"ftsmc: the device on {re.escape(repr(emu.link))} dropped [12] frames "
                        r"of another session: another process writes to this link", lines[0])
    assert env.lifecycle.notes().count(lines[0].removeprefix("ftsmc: ")) == 1


# -- (c) a stale link ---------------------------------------------------------------------------


def test_a_link_whose_target_is_gone_or_newer_is_refused_before_anything_is_opened(tmp_path):
    link, target = tmp_path / "ttyRIG", tmp_path / "pts-7"
    os.symlink(target, link)
    with pytest.raises(HandshakeError, match=r"^refusing '.*ttyRIG' links to '.*pts-7', which "
                                             r"does not exist: the device that made the link "
                                             r"is gone$"):
        ftsmc.envs.make("hardware", port=str(link))
    time.sleep(0.05)  # past the file system clock's granularity
    target.write_bytes(b"")  # another port took the name after the link was made
    with pytest.raises(HandshakeError, match=r"^refusing '.*ttyRIG' links to '.*pts-7', which "
                                             r"is \d+ ms newer than the link: the device that "
                                             r"made the link is gone and another port took its "
                                             r"name$"):
        ftsmc.envs.make("hardware", port=str(link))
    os.unlink(link)
    os.symlink(target, link)  # made again after the target: it passes, and is opened
    with pytest.raises(HandshakeError, match=r"^cannot open '.*ttyRIG': .*Inappropriate ioctl"):
        ftsmc.envs.make("hardware", port=str(link))


def test_the_link_of_a_killed_emulator_is_refused(tmp_path):
    emu = EmulatorProcess(tmp_path / "rig").start()
    target = os.readlink(emu.link)
    # SIGKILL of the process alone (EmulatorProcess.kill would tidy the link up, as its
    # owner should): the link stays behind, its pty is gone (or reused by another)
    emu.process.kill()
    emu.process.wait()
    assert os.path.islink(emu.link)
    with pytest.raises(HandshakeError, match=rf"^refusing {emu.link!r} links to {target!r}, "
                                             r"which (does not exist|is \d+ ms newer than the "
                                             r"link)"):
        ftsmc.envs.make("hardware", port=emu.link)
    emu.stop()


# -- (d) DISARM confirmed ------------------------------------------------------------------------


def disarms_after_last_arm(frames: list[tuple]) -> list[tuple]:
    arm = max(i for i, f in enumerate(frames) if f[0] == "ARM")
    return frames[arm:]


def test_disarm_is_confirmed_by_ack_and_a_disarmed_report(rig):
    emu, make = rig
    env = make(duration_s=0.05)
    env.reset()
    stats = env.run_statistics()
    assert math.isnan(stats["hw_disarm_confirmed"]) and math.isnan(stats["hw_disarm_s"])
    ts = env.step(np.array([1.0]))
    while not ts.last():
        ts = env.step(np.array([1.0]))
    assert env.stop_reason == "duration reached" and env.state is AdapterState.CONFIGURED
    d = env.session.disarm
    assert d.confirmed and d.retries == 0 and 0.0 < d.elapsed_s < 1.0
    assert d.detail.startswith("DISARM confirmed (duration reached): device DISARMED ")
    assert d.detail.endswith(" ms after the first DISARM, 0 sent again")
    assert d.detail in env.lifecycle.notes()
    stats = env.run_statistics()
    assert (stats["hw_disarm_confirmed"], stats["hw_disarm_retries"]) == (1.0, 0.0)
    assert stats["hw_disarm_s"] == d.elapsed_s
    env.close()
    tail = disarms_after_last_arm(host_frames(emu))
    assert tail.count(("DISARM", None)) == 1 and tail[-2:] == [("FORCE_COMMAND", 0),
                                                               ("DISARM", None)]


def test_a_lost_disarm_is_sent_again_and_confirmed(rig, monkeypatch):
    emu, make = rig
    env = make(duration_s=0.02)
    env.reset()
    transport = env.session.transport
    send = transport.send
    lost = []

    def lossy_send(message):  # the first DISARM never reaches the device
        if type(message) is Disarm and not lost:
            lost.append(message.seq)
            return 0
        return send(message)

    monkeypatch.setattr(transport, "send", lossy_send)
    ts = env.step(np.array([1.0]))
    while not ts.last():
        ts = env.step(np.array([1.0]))
    d = env.session.disarm
    assert len(lost) == 1 and d.confirmed and d.retries == 1
    assert d.elapsed_s >= ANSWER_TIMEOUT_S  # it waited for the first one's answer
    assert d.detail.startswith("DISARM confirmed (duration reached): device DISARMED ")
    assert d.detail.endswith(" ms after the first DISARM, 1 sent again")
    assert d.detail in env.lifecycle.notes() and env.state is AdapterState.CONFIGURED
    assert env.run_statistics()["hw_disarm_retries"] == 1.0
    env.close()
    tail = disarms_after_last_arm(host_frames(emu))
    assert tail.count(("DISARM", None)) == 1  # the one sent again; the first was lost
    assert tail[-3:] == [("FORCE_COMMAND", 0), ("FORCE_COMMAND", 0), ("DISARM", None)]


def test_a_disarm_never_answered_loses_the_link_after_the_link_timeout(rig):
    emu, make = rig
    env = make(link_timeout_s=0.25)
    env.reset()
    for _ in range(5):
        env.step(np.array([1.0]))
    os.kill(emu.pid, signal.SIGSTOP)  # the device answers nothing from now on
    t0 = time.monotonic()
    env.close()  # zero, DISARM, ... until 250 ms pass without an answer
    waited = time.monotonic() - t0
    d = env.session.disarm
    # one DISARM every 50 ms until 250 ms have passed (fewer if this host was descheduled)
    assert not d.confirmed and 0 <= d.retries <= 4 and 0.25 <= d.elapsed_s <= waited
    sent = d.retries + 1
    assert d.detail == f"DISARM not confirmed: {sent} DISARMs sent, none answered within 250 ms"
    assert d.detail in env.lifecycle.notes()
    assert f"link lost: {d.detail}" in env.faults
    assert env.lifecycle.path()[-2:] == ["fault", "disconnected"]
    stats = env.run_statistics()
    assert stats["hw_disarm_confirmed"] == 0.0 and stats["hw_disarm_retries"] == d.retries
    os.kill(emu.pid, signal.SIGCONT)


def test_a_link_lost_while_armed_records_an_unconfirmed_disarm(rig):
    emu, make = rig
    env = make(link_timeout_s=0.1)
    env.reset()
    for _ in range(5):
        env.step(np.array([1.0]))
    emu.kill()  # the cable is pulled: one zero + DISARM is tried, nothing can confirm it
    with pytest.raises(LinkLostError):
        for _ in range(1000):
            env.step(np.array([1.0]))
    d = env.session.disarm
    assert not d.confirmed and d.retries == 0 and d.elapsed_s == 0.0
    assert d.detail == f"DISARM not confirmed: {env.faults[0]}"
    assert env.faults[0].startswith("link lost: ")
    stats = env.run_statistics()
    assert (stats["hw_disarm_confirmed"], stats["hw_disarm_retries"]) == (0.0, 0.0)
