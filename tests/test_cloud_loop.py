"""The fleet Cloud's loop: what has arrived is taken before a run-out wait is judged.

A fleet Cloud flies its UAVs one after another; a UAV's sensor packet can arrive while the
process flies the others, and its wait may run out meanwhile.  The loop must hand that
packet to its flight before it wakes the flight at its deadline, or the flight counts a
deadline miss (and flies tick k without y(k)) for a packet it holds.  The loop runs here
with a scripted inbox in place of a Zenoh session and flights that log what is done to
them (a unit test of the loop alone: tests/test_fleet.py flies it for real)."""

from __future__ import annotations

import time
import types

from cloudwing.cloud_node.node import CloudNode, CloudNodeSettings
from cloudwing.common.transport import Arrival, StopFlag


class _Inbox:
    """ZenohNode's get/close/process_summary over a list of arrivals."""

    def __init__(self, items: list[Arrival]) -> None:
        self.items = items

    def get(self, timeout_s: float) -> Arrival | None:
        return self.items.pop(0) if self.items else None

    def close(self) -> None:
        pass

    def process_summary(self) -> dict:
        return {}


class _Flight:
    """What the loop reads of a CloudFlight, and a log of the calls it makes."""

    def __init__(self, uav_id: str, log: list[tuple[str, str]], stop: StopFlag) -> None:
        self.uav_id, self.log, self.stop = uav_id, log, stop
        self.scheduled: int | None = None
        self.left_at = None
        self.ticks_done = 0
        self.alive = {"uav": True, "relay": True, "cloud": True}

    def pump(self, ch: str, item: Arrival) -> None:
        self.log.append(("pump", self.uav_id))

    def advance(self, now: int, hand: bool = True) -> int | None:
        # the loop hands a flight's records itself, after its burst's answers (#13)
        self.log.append(("advance" if not hand else "advance and hand", self.uav_id))
        if len(self.log) > 1:
            self.stop.trip()
        # the first call (before the loop): a deadline that has run out by the first turn
        return time.monotonic_ns() - 1 if len(self.log) == 1 else None

    def hand(self) -> None:
        self.log.append(("hand", self.uav_id))

    def summary(self) -> dict:
        return {}


def test_a_packet_that_has_arrived_is_taken_before_its_flights_deadline_is_judged():
    log: list[tuple[str, str]] = []
    node = CloudNode.__new__(CloudNode)
    node.s = CloudNodeSettings(timing="realtime")
    node.stop = StopFlag()
    node.flights = {"uav1": _Flight("uav1", log, node.stop)}
    node.node = _Inbox([Arrival(("uav1", "sensor"), 0, 0, b"y(k)")])
    node.trunk = None
    node.open = types.MethodType(lambda self: None, node)
    node.run()
    # before the loop: the flight's first advance (which set the deadline that ran out)
    assert log[:2] == [("advance", "uav1"), ("hand", "uav1")]
    assert log[2:] == [("pump", "uav1"), ("advance", "uav1"), ("hand", "uav1")], log


def test_a_flight_woken_at_its_deadline_hands_its_records_after_its_answer():
    """The other way into a flight: its wait ran out with nothing arrived (#13: the wake
    loop hands too, after advancing it, not inside it)."""
    log: list[tuple[str, str]] = []
    node = CloudNode.__new__(CloudNode)
    node.s = CloudNodeSettings(timing="realtime")
    node.stop = StopFlag()
    node.flights = {"uav1": _Flight("uav1", log, node.stop)}
    node.node = _Inbox([])
    node.trunk = None
    node.open = types.MethodType(lambda self: None, node)
    node.run()
    assert log == [("advance", "uav1"), ("hand", "uav1")] * 2, log
