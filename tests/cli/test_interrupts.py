"""The CLI's re-delivery of a Ctrl-C / SIGTERM that landed in a finalizer (uav_replay/cli/main.py)."""

from __future__ import annotations

import time
from types import SimpleNamespace

import pytest

from uav_replay.cli import main as cli_main


def test_an_interrupt_lost_in_a_finalizer_is_raised_after_the_hook_returns(monkeypatch) -> None:
    """Raised inside the hook, it was printed ("Exception ignored in sys.unraisablehook", a
    traceback) and lost; it must come after the hook, in the main thread's own code."""
    monkeypatch.setattr(cli_main, "_in_command", [True])
    lost = SimpleNamespace(exc_type=KeyboardInterrupt, exc_value=KeyboardInterrupt(), exc_traceback=None,
                           err_msg=None, object=None)
    returned = False
    with pytest.raises(KeyboardInterrupt):
        cli_main._unraisable(lost)
        returned = True
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline:
            time.sleep(0.01)
    assert returned  # the hook itself did not raise


def test_no_interrupt_once_the_command_has_ended(monkeypatch) -> None:
    monkeypatch.setattr(cli_main, "_in_command", [True])
    lost = SimpleNamespace(exc_type=KeyboardInterrupt, exc_value=KeyboardInterrupt(), exc_traceback=None,
                           err_msg=None, object=None)
    cli_main._unraisable(lost)
    cli_main._in_command[0] = False  # the command returned (or raised its own error) at once
    time.sleep(0.5)  # no KeyboardInterrupt arrives: it would fail this test
