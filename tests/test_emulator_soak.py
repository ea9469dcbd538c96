"""The device emulator left idle for two minutes with a host session every 10 s.

Its own file, because it is two minutes of mostly sleeping: ``make test`` starts it first on a
worker of its own (tests/conftest.py) while the other workers run the logic tests, instead of
adding its two minutes to the one-at-a-time stage. Its bounds were measured on a host at load
average 11 (docs/hardware.md), so the workers beside it do not decide it.
"""

from __future__ import annotations

import pytest


@pytest.mark.slow
def test_two_minute_soak_keeps_answering_and_idles_cheaply():
    """Two minutes of an idle emulator with a host session every 10 s (the hour-long version
    is scripts/emulator_soak.py): every session connects and reads its reports, and with no
    host attached the emulator uses under 5 % of a core (measured 1.5 %, docs/hardware.md)."""
    from ftsmc.bench.hardware import soak_emulator

    r = soak_emulator(duration_s=120.0, every_s=10.0, session_s=0.5)
    print(f"soak: {r}")
    assert r["sessions"] >= 10 and r["failed_sessions"] == 0
    # a 0.5 s session has 500 ticks; a loaded host answers fewer (measured 257 per session at
    # load average 11), but every session must stream
    assert r["reports_read"] >= 100 * r["sessions"]
    assert r["idle_cpu_percent"] < 5.0
    assert r["host_hangups"] >= r["sessions"]  # each session ended when its host closed
