"""Bc re-synchronised from Ba's report (controller_buffer ``follow_reports=True``).

Each sensor packet carries (packet tick, element) of what Ba applied at the previous
tick.  When an ACK is lost Algorithm 1 alone loses step with Ba; ``reported`` then names
the input Ba really applied and ``resync`` puts Bc's packet and index where Ba's are, so
from the next tick Bc again predicts exactly what the actuators play.  The loop below is
the Cloud's order of a tick (cloud_node/cloud.py): report -> resync -> send -> ACK -> step.
"""

from __future__ import annotations

import numpy as np
import pytest

from cloudwing.cloud_node.controller_buffer import ControllerBuffer
from cloudwing.uav_node.actuator_buffer import ActuatorBuffer

N_B = 4
U0 = np.array([-1.0, 1.0])


def packet(k: int, n: int = N_B) -> np.ndarray:
    """Element j of the packet of tick k is (100 k + j, -(100 k + j)): all distinct."""
    v = 100.0 * k + np.arange(n, dtype=float)
    return np.stack([v, -v], axis=1)


def test_a_lost_ack_is_repaired_by_the_next_sensor_report():
    ba = ActuatorBuffer(U0)
    bc = ControllerBuffer(N_B, U0, follow_reports=True)
    # tick 0: packet 0 taken and acked
    ba.offer(0, packet(0))
    np.testing.assert_array_equal(bc.step(0, packet(0), None, 0), ba.output(0))
    # tick 1: packet 1 taken, its ACK lost: Bc believes element 1 of packet 0
    ba.offer(1, packet(1))
    u_a1 = ba.output(1)
    u_kf1 = bc.step(1, packet(1), None, -1)
    assert not np.array_equal(u_kf1, u_a1), "Algorithm 1 alone should be out of step here"
    # tick 2: packet 2 lost; the sensor packet of tick 2 says Ba played (1, 0) at tick 1
    ba_tick, ba_index = ba.report
    assert (ba_tick, ba_index) == (1, 0)
    np.testing.assert_array_equal(bc.reported(ba_tick, ba_index), u_a1)
    bc.resync(2, ba_tick)
    u_a2 = ba.output(2)
    u_kf2 = bc.step(2, packet(2), None, -1)
    np.testing.assert_array_equal(u_kf2, u_a2)
    assert (bc.tick, bc.index) == (ba.tick, ba.index) == (1, 1)
    for k in range(3, 10):                          # and stays in step while Ba holds
        np.testing.assert_array_equal(bc.step(k, packet(k), None, -1), ba.output(k))
        assert (bc.tick, bc.index) == ba.report


def test_resync_when_already_in_step_changes_nothing():
    ba = ActuatorBuffer(U0)
    bc = ControllerBuffer(N_B, U0, follow_reports=True)
    twin = ControllerBuffer(N_B, U0, follow_reports=True)
    for k in range(8):
        if k > 0:                                      # the report of k-1, then tick k
            bc.resync(k, ba.report[0])
        taken = ba.offer(k, packet(k)) if k in (0, 2) else False
        ba.output(k)
        a = bc.step(k, packet(k), None, k if taken else -1)
        b = twin.step(k, packet(k), None, k if taken else -1)
        np.testing.assert_array_equal(a, b)
        assert (bc.tick, bc.index) == (twin.tick, twin.index)


def test_before_any_packet_the_report_is_the_initial_input():
    ba = ActuatorBuffer(U0)
    bc = ControllerBuffer(N_B, U0, follow_reports=True)
    ba.output(0)
    assert ba.report == (-1, -1)
    np.testing.assert_array_equal(bc.reported(*ba.report), U0)
    bc.step(0, packet(0), None, -1)
    bc.resync(1, -1)                                   # nothing to follow: unchanged
    np.testing.assert_array_equal(bc.step(1, packet(1), None, -1), U0)


def test_a_packet_older_than_the_memory_is_not_reported():
    bc = ControllerBuffer(N_B, U0, follow_reports=True)
    for k in range(N_B + 6):
        bc.step(k, packet(k), None, 0 if k == 0 else -1)
    assert bc.reported(0, N_B - 1) is None             # sent N_B + 6 ticks ago: forgotten
    np.testing.assert_array_equal(bc.reported(5, 2), packet(5)[2])
    plain = ControllerBuffer(N_B, U0)                  # without follow_reports: no memory
    plain.step(0, packet(0), None, 0)
    assert plain.reported(0, 0) is None


def _fly(seed: int, follow: bool, steps: int = 3000) -> tuple[int, int]:
    """Random control loss, delay and ACK loss; Cloud-order resync when ``follow``.

    Returns (ticks checked, of those the ticks out of step).  A tick is checked when the
    report of k-1 arrived and at k Ba took no packet, or took packet k and its ACK arrived:
    then Bc must be in step."""
    rng = np.random.default_rng(seed)
    ba = ActuatorBuffer(U0)
    bc = ControllerBuffer(N_B, U0, follow_reports=follow)
    in_flight: dict[int, list[int]] = {}
    u_kf_prev = u_a_prev = U0
    checked = wrong = 0
    for k in range(steps):
        report_ok = rng.random() > 0.2                  # the sensor packet of tick k
        report = ba.report
        if follow and report_ok:
            u_applied = bc.reported(*report)
            if u_applied is not None:
                if k > 0:
                    np.testing.assert_array_equal(u_applied, u_a_prev)
                if not np.array_equal(u_applied, u_kf_prev):
                    bc.resync(k, report[0])
        if rng.random() > 0.3:                          # control packet k: lost or delayed
            in_flight.setdefault(k + int(rng.choice([0, 0, 0, 1, 2])), []).append(k)
        acked = -1
        for j in in_flight.pop(k, []):
            if ba.offer(j, packet(j)):
                acked = max(acked, j)
        u_a = ba.output(k)
        ack_ok = rng.random() > 0.3
        u_kf = bc.step(k, packet(k), None, acked if ack_ok else -1)
        same = np.array_equal(u_kf, u_a) and (bc.tick, bc.index) == ba.report
        remembered = report[0] < 0 or k - report[0] < N_B + 4
        if report_ok and remembered and (acked < 0 or (acked == k and ack_ok)):
            checked += 1
            wrong += not same
        u_kf_prev, u_a_prev = u_kf, u_a
    return checked, wrong


@pytest.mark.parametrize("seed", range(4))
def test_with_reports_bc_follows_ba_through_ack_loss_delay_and_drops(seed):
    checked, wrong = _fly(seed, follow=True)
    assert checked > 1000
    assert wrong == 0, f"{wrong} of {checked} ticks out of step after a report"
    # the same flight without the reports: Algorithm 1 alone is out of step on those ticks
    checked_plain, wrong_plain = _fly(seed, follow=False)
    assert checked_plain == checked and wrong_plain > 100, (wrong_plain, checked_plain)
