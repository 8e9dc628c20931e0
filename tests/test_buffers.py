"""Issue #3: Algorithm 1 (controller buffer Bc) line by line, and the actuator buffer Ba."""

from __future__ import annotations

import numpy as np
import pytest

from cloudwing.cloud_node.controller_buffer import ControllerBuffer
from cloudwing.uav_node.actuator_buffer import ActuatorBuffer

N_B = 4


def packet(k: int, n: int = N_B) -> np.ndarray:
    """A recognisable sequence: element j of the packet of tick k is 100 k + j."""
    return (100.0 * k + np.arange(n, dtype=float)).reshape(n, 1)


# (ACK pattern over ticks 0.., expected u_KF per tick) -- written out from Algorithm 1
CASES = [
    ("all acked", [1, 1, 1, 1], [0, 100, 200, 300]),
    ("one drop plays element 2", [1, 0, 1], [0, 1, 200]),
    ("drops up to N_B", [1, 0, 0, 0], [0, 1, 2, 3]),
    ("beyond N_B holds Bc.u(N_B)", [1, 0, 0, 0, 0, 0, 1], [0, 1, 2, 3, 3, 3, 600]),
    ("nothing acked yet holds the initial input", [0, 0, 1, 0], [-1, -1, 200, 201]),
]


@pytest.mark.parametrize("name,acks,expected", CASES, ids=[c[0] for c in CASES])
def test_algorithm_1_table(name, acks, expected):
    bc = ControllerBuffer(N_B, np.array([-1.0]))
    out = [bc.step(k, packet(k), np.arange(k, k + N_B), k if a else -1)[0]
           for k, a in enumerate(acks)]
    assert out == expected


def test_algorithm_1_index_after_ack_and_drops():
    bc = ControllerBuffer(N_B, np.zeros(1))
    bc.step(0, packet(0), np.arange(N_B), 0)
    assert bc.i == 2                      # line 4: i <- i + 1 after i <- 1
    for k in range(1, 4):
        bc.step(k, packet(k), np.arange(k, k + N_B), -1)
    assert bc.i == N_B + 1                # lines 6-7 ran three times
    bc.step(4, packet(4), np.arange(4, 4 + N_B), -1)
    assert bc.i == N_B + 1                # line 9 does not advance i
    np.testing.assert_array_equal(bc.T, np.arange(N_B))   # Bc.T <- P_MPC.T (line 3)


def test_ba_keeps_newest_and_ignores_reordered_older_packets():
    ba = ActuatorBuffer(np.array([-1.0]))
    assert ba.output(0)[0] == -1.0
    assert ba.offer(2, packet(2))
    assert not ba.offer(1, packet(1))     # late, older: never replaces a newer one
    assert not ba.offer(2, packet(2))     # duplicate
    assert ba.output(2)[0] == 200
    assert ba.output(4)[0] == 202
    assert ba.output(9)[0] == 203         # exhausted: hold the last element
    assert ba.exhausted(6) and not ba.exhausted(5)
    assert ba.offer(7, packet(7))
    assert ba.output(7)[0] == 700


def test_ba_takes_a_late_packet_if_it_is_still_newer():
    ba = ActuatorBuffer(np.zeros(1))
    ba.offer(0, packet(0))
    assert ba.offer(2, packet(2))         # packet of tick 2 arrives late, at tick 3
    assert ba.output(3)[0] == 201


@pytest.mark.parametrize("seed", range(5))
def test_bc_equals_ba_tick_for_tick_with_truthful_acks(seed):
    rng = np.random.default_rng(seed)
    n_b = int(rng.integers(1, 8))
    ba = ActuatorBuffer(np.array([-1.0]))
    bc = ControllerBuffer(n_b, np.array([-1.0]))
    for k in range(400):
        seq = packet(k, n_b)
        arrived = rng.random() > 0.6                 # heavy loss, long runs beyond N_B
        taken = ba.offer(k, seq) if arrived else False
        u_a = ba.output(k)
        u_kf = bc.step(k, seq, np.arange(k, k + n_b), k if taken else -1)
        assert u_kf[0] == u_a[0], f"tick {k}: Bc {u_kf[0]} != Ba {u_a[0]}"
        assert bc.index == ba.index


def test_bc_sync_late_follows_an_ack_that_names_an_older_packet():
    ba = ActuatorBuffer(np.zeros(1))
    bc = ControllerBuffer(N_B, np.zeros(1), sync_late=True)
    plain = ControllerBuffer(N_B, np.zeros(1))
    # tick 0 delivered; tick 1's packet is delayed and arrives at tick 2; tick 2's is lost
    arrivals = {0: [0], 1: [], 2: [1], 3: []}
    for k in range(4):
        taken = -1
        for j in arrivals[k]:
            if ba.offer(j, packet(j)):
                taken = j
        u_a = ba.output(k)[0]
        u_kf = bc.step(k, packet(k), np.arange(k, k + N_B), taken)[0]
        u_plain = plain.step(k, packet(k), np.arange(k, k + N_B), taken if taken == k else -1)
        assert u_kf == u_a
    assert u_plain[0] != u_a          # plain Algorithm 1 loses step with a delayed packet


def test_bc_refuses_zero_length():
    with pytest.raises(ValueError, match="N_B"):
        ControllerBuffer(0, np.zeros(1))
