"""The process's one SIGTERM guard (envs/signals.py): nested holders share one handler, SIGTERM
raises Terminated once, the previous handler comes back when the last holder leaves."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap

import pytest

from ftsmc.envs.signals import SigtermGuard, Terminated, handlers_installed, sigterm_guard


def test_nested_holders_share_one_handler_and_restore_the_previous_one():
    def previous(signum, frame):
        raise AssertionError("the previous handler must not run while a guard is held")

    old = signal.signal(signal.SIGTERM, previous)
    try:
        adapter = SigtermGuard()
        assert adapter.acquire() and not adapter.acquire()  # idempotent per holder
        handler = signal.getsignal(signal.SIGTERM)
        with sigterm_guard():  # a log's run_guard inside an open adapter
            assert handlers_installed() == 2 and signal.getsignal(signal.SIGTERM) is handler
            with pytest.raises(Terminated) as info:
                os.kill(os.getpid(), signal.SIGTERM)
            assert info.value.code == 143
        assert handlers_installed() == 1 and signal.getsignal(signal.SIGTERM) is handler
        adapter.release()
        adapter.release()
        assert handlers_installed() == 0 and signal.getsignal(signal.SIGTERM) is previous
    finally:
        signal.signal(signal.SIGTERM, old)


def test_run_guard_inside_an_adapter_hold_finishes_the_log_and_exits_143(tmp_path):
    # One SIGTERM, one exception: run_guard logs "aborted: SIGTERM" and the process exits 143.
    child = textwrap.dedent(f"""
        import os, signal
        from ftsmc.envs.signals import SigtermGuard
        from ftsmc.io import run_guard

        class Sink:
            events = []
            def log_event(self, t, kind, text): self.events.append((kind, text))
            def finish(self, metrics): open({str(tmp_path / "finished")!r}, "w").write(
                repr(self.events))

        hold = SigtermGuard(); hold.acquire()
        with run_guard(Sink()):
            os.kill(os.getpid(), signal.SIGTERM)
            while True:
                pass
    """)
    p = subprocess.run([sys.executable, "-c", child], capture_output=True, text=True,
                       timeout=30)
    assert p.returncode == 143, p.stderr
    assert (tmp_path / "finished").read_text().startswith("[('aborted', 'SIGTERM")
