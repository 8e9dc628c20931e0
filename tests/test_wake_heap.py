"""The fleet Cloud's wake-up heap (:meth:`cloud_node.node.CloudNode._schedule`): dropping
its stale entries must leave every wake-up as it was, and keep the heap bounded when every
phase moves a flight's deadline later (lockstep: now + the stall timeout)."""

from __future__ import annotations

import heapq
import random
import types

from cloudwing.cloud_node.node import COMPACT_PER_FLIGHT, CloudNode


def _pops(schedule, n_flights: int, seed: int) -> tuple[list[tuple[int, str]], int]:
    """Random deadlines scheduled and popped as CloudNode.run does; the live wake-ups in
    the order they came due, and the largest heap seen."""
    rng = random.Random(seed)
    flights = {f"uav{i}": types.SimpleNamespace(uav_id=f"uav{i}", scheduled=None)
               for i in range(n_flights)}
    node = types.SimpleNamespace(flights=flights)
    wake: list[tuple[int, str]] = []
    due, biggest, now = [], 0, 0
    for _ in range(3000):
        now += rng.randint(0, 3)
        f = flights[f"uav{rng.randrange(n_flights)}"]
        # mostly later (a lockstep phase), sometimes earlier, sometimes nothing to wait for
        at = rng.choice([now + rng.randint(50, 200), now + rng.randint(1, 20), None])
        schedule(node, f, at, wake)
        biggest = max(biggest, len(wake))
        while wake and wake[0][0] <= now:
            at, uid = heapq.heappop(wake)
            if at == flights[uid].scheduled:
                flights[uid].scheduled = None
                due.append((at, uid))
    return due, biggest


def _never_compacted(self, f, at, wake) -> None:
    if at is not None and at != f.scheduled:
        heapq.heappush(wake, (at, f.uav_id))
        f.scheduled = at


def test_dropping_stale_entries_changes_no_wake_up_and_bounds_the_heap():
    for seed in range(5):
        want, grown = _pops(_never_compacted, 7, seed)
        got, biggest = _pops(CloudNode._schedule, 7, seed)
        assert got == want and len(got) > 100
        assert biggest <= COMPACT_PER_FLIGHT * 7 + 1 < grown
