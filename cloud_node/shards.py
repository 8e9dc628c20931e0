"""Cloud shards (issue #10): which Cloud process commands which UAV of a fleet.

Rendezvous (highest-random-weight) hashing: every shard ranks itself for each UAV by
SHA-256 of ``shard/uav``; the highest-ranked shard is the UAV's primary and the next its
hot standby (:mod:`cloud_node.node`, ``standby``), so every UAV is followed by two shards
in step from its first tick.  A shard that dies (SIGKILL, its link gone) hands each of
its UAVs to that UAV's standby at a tick boundary, with the standby's next epoch (shard
I commands only with epochs I mod 1025: :func:`cloud_node.handover.next_epoch`), as a lone
standby takes over; the others' UAVs do not move.  Every shard computes the same
assignment from the shard count alone: no coordinator, no message.
"""

from __future__ import annotations

import hashlib

from cloudwing.common.errors import ConfigError


def shard_names(n: int) -> list[str]:
    if not 1 <= n <= 1024:
        raise ConfigError("command line", "--shards", f"must be in [1, 1024], got {n}")
    return [f"shard{i + 1}" for i in range(n)]


def ranking(uav_id: str, shards: list[str]) -> list[str]:
    """The shards in the UAV's order of preference (deterministic, uniform)."""
    return sorted(shards, key=lambda s: hashlib.sha256(f"{s}/{uav_id}".encode()).digest(),
                  reverse=True)


def assignment(uav_ids: list[str], shards: list[str], me: str) -> dict[str, bool]:
    """The UAVs shard ``me`` serves: uav id -> True when it is that UAV's standby
    (False: its primary); UAVs it neither commands nor follows are absent."""
    if me not in shards:
        raise ConfigError("command line", "--shard", f"{me} is not one of {shards[0]} .. "
                          f"{shards[-1]}")
    out = {}
    for u in uav_ids:
        r = ranking(u, shards)
        if r[0] == me:
            out[u] = False
        elif len(r) > 1 and r[1] == me:
            out[u] = True
    return out
