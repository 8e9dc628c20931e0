"""The Zenoh edge's own logic that needs no network: bounded session close."""

from __future__ import annotations

import threading
import time

from common import transport


class _Session:
    def __init__(self, block_s: float, fail: bool = False) -> None:
        self.block_s, self.fail, self.closed = block_s, fail, threading.Event()

    def close(self) -> None:
        time.sleep(self.block_s)
        if self.fail:
            raise RuntimeError("close operation timed out")
        self.closed.set()


def test_a_stuck_close_is_abandoned_and_remembered(monkeypatch, capsys):
    monkeypatch.setattr(transport, "CLOSE_TIMEOUT_S", 0.2)
    monkeypatch.setattr(transport, "SESSIONS_LEFT_OPEN", [])
    s = _Session(block_s=3.0)
    transport._close_bounded("relay", s)
    assert not s.closed.is_set()                # returned while the close was still going
    assert transport.SESSIONS_LEFT_OPEN == ["relay"]
    assert "did not close" in capsys.readouterr().err


def test_a_failing_close_is_reported_and_a_quick_one_is_silent(monkeypatch, capsys):
    monkeypatch.setattr(transport, "SESSIONS_LEFT_OPEN", [])
    transport._close_bounded("uav", _Session(block_s=0.0, fail=True))
    assert "close operation timed out" in capsys.readouterr().err
    s = _Session(block_s=0.0)
    transport._close_bounded("cloud", s)
    assert s.closed.is_set() and capsys.readouterr().err == ""
    assert transport.SESSIONS_LEFT_OPEN == []
