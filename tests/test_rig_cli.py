"""``ftsmc rig status`` and ``ftsmc rig clear-faults`` against the device emulator."""

from __future__ import annotations

import os
import time

from ftsmc.cli import main as cli
from ftsmc.envs.emulator import EmulatorProcess
from ftsmc.envs.hardware import (
    Ack,
    Arm,
    Configure,
    DeviceInfo,
    Hello,
    SequenceCounter,
    SerialTransport,
    StateReport,
)

SESSION = 0x7E57_0001  # this test's protocol session nonce


def latch_watchdog(port: str) -> None:
    """A host that arms and then never commands (as one killed with SIGKILL): WATCHDOG."""
    seq = SequenceCounter()
    with SerialTransport(port) as t:
        def wait_for(kind):
            deadline = time.monotonic() + 2.0
            while time.monotonic() < deadline:
                for m in t.receive(0.05):
                    if isinstance(m, kind) and (kind is not StateReport or m.fault_flags):
                        return m
            raise AssertionError(f"no {kind.__name__}")

        t.send(Hello(seq.next(), session=SESSION))
        wait_for(DeviceInfo)
        t.send(Configure(seq.next(), 1000, 2000, 1000, 0, 0, -30000, 30000, 1000, 100_000, 250_000,
                         1000, session=SESSION))
        wait_for(Ack)
        t.send(Arm(seq.next(), session=SESSION))
        wait_for(Ack)
        wait_for(StateReport)  # one that shows the fault: no command for 2 ms


def test_status_shows_a_latched_fault_and_clear_faults_clears_it(tmp_path, capsys):
    with EmulatorProcess(tmp_path / "rig") as emu:
        latch_watchdog(emu.link)
        assert cli.main(["rig", "status", "--port", emu.link]) == 0
        out = capsys.readouterr().out
        assert "id 0x5eed0001" in out and "faults    WATCHDOG" in out
        assert cli.main(["rig", "clear-faults", "--port", emu.link]) == 0
        assert "cleared   faults now none" in capsys.readouterr().out
        assert cli.main(["rig", "status", "--port", emu.link]) == 0
        assert "faults    none" in capsys.readouterr().out
    events = [e for e in emu.records() if e["ev"] in ("fault", "clear")]
    assert [e["ev"] for e in events] == ["fault", "clear"]
    assert not [e for e in emu.records() if e.get("type") == "ARM"][1:]  # never armed again


def test_a_port_without_a_device_exits_1_with_one_line(tmp_path, capsys):
    # A character device with no rig behind it: the command tried, and says why it failed.
    assert cli.main(["rig", "status", "--port", os.devnull]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("ftsmc rig: cannot open")
    # No such port, or a file that is no device: bad input, nothing tried (exit 2).
    (tmp_path / "a-file").write_text("")
    for port, why in ((tmp_path / "none", "an existing serial port (no such file)"),
                      (tmp_path / "a-file", "a serial port (a character device")):
        assert cli.main(["rig", "status", "--port", str(port)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and f"--port must satisfy {why}" in err[0]
