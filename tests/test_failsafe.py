"""Onboard safe mode (uav_node/failsafe.py) and its state machine in UavFrontEnd.actuate.

Entered when Ba has been played out for ``grace_ticks`` (with ``on_buffer_exhausted``), or
once played out after the Cloud is declared lost (with ``on_cloud_lost``); left when a
packet is taken.  Its command pushes pitch and roll back to trim within the servo limits,
and flown on the nonlinear plant it really brings the aircraft back.
"""

from __future__ import annotations

import numpy as np
import pytest

from cloudwing.common.airframe import load_named_airframe
from cloudwing.common.flight_model import AIL, ELEV, PHI, THETA, THR, P, Q
from cloudwing.common.measurement import N_MEASUREMENTS, Y_P, Y_PHI, Y_Q, Y_THETA
from cloudwing.common.packets import ControlPacket
from cloudwing.common.scenario import load_scenario
from cloudwing.common.trim import solve_trim
from cloudwing.uav_node.frontend import UavFrontEnd

AF = load_named_airframe("ultrastick25e")
TS_NS = 20_000_000


def front_end(failsafe: dict, flight: dict | None = None) -> UavFrontEnd:
    sc = load_scenario("paper", {"failsafe": failsafe, "flight": flight or {}})
    return UavFrontEnd(AF, sc, seed=0)


def packet(fe: UavFrontEnd, tick: int, rows: int) -> ControlPacket:
    """A sequence near trim whose rows are all different from trim and from each other."""
    seq = np.tile(fe.ba.seq[0], (rows, 1))
    seq[:, ELEV] += np.radians(2.0) + 0.001 * np.arange(rows) + 1e-4 * tick
    return ControlPacket.from_array("uav1", tick, tick * TS_NS, TS_NS, seq)


def tick(fe: UavFrontEnd, k: int, packets: list[ControlPacket]) -> int:
    fe.sense(k, k * TS_NS)
    acked = fe.actuate(k, packets)
    fe.advance()
    return acked


def _trim_theta() -> float:
    f = load_scenario("paper").flight
    return solve_trim(AF, airspeed_m_s=f.airspeed_mps, altitude_m=f.trim_altitude_m,
                      gamma_rad=f.gamma_rad).theta_rad


# ------------------------------------------------------------- the state machine
@pytest.mark.parametrize("grace", [0, 2, 5])
@pytest.mark.parametrize("rows", [1, 3])
def test_safe_mode_starts_grace_ticks_after_the_buffer_runs_out(grace, rows):
    fe = front_end({"on_buffer_exhausted": True, "on_cloud_lost": False, "grace_ticks": grace})
    first = 3                                         # nothing before: waiting is not loss
    enter = first + rows + grace
    sent = packet(fe, first, rows)
    for k in range(enter + 10):
        acked = tick(fe, k, [sent] if k == first else [])
        assert acked == (first if k == first else -1)
        assert fe.safe_mode == (k >= enter), f"k={k}: safe_mode {fe.safe_mode}, enter {enter}"
        if k >= enter:
            np.testing.assert_array_equal(fe.u_a, fe.failsafe.command(fe.y))
            assert not any(np.array_equal(fe.u_a, row) for row in sent.u)
        elif k >= first:                               # Ba plays the sequence, then holds
            np.testing.assert_array_equal(fe.u_a, sent.u[min(k - first, rows - 1)])


def test_no_packet_yet_is_not_an_exhausted_buffer():
    fe = front_end({"on_buffer_exhausted": True, "on_cloud_lost": False, "grace_ticks": 0})
    trim_u = fe.u_a.copy()
    for k in range(fe.link_loss_ticks - 1):        # (a silence of link_loss_s is, below)
        tick(fe, k, [])
        assert not fe.safe_mode, k
        np.testing.assert_array_equal(fe.u_a, trim_u)   # the initial input, held


def test_a_new_packet_ends_safe_mode_an_older_one_does_not():
    fe = front_end({"on_buffer_exhausted": True, "on_cloud_lost": False, "grace_ticks": 2})
    p0 = packet(fe, 0, 3)
    tick(fe, 0, [p0])
    for k in range(1, 8):
        tick(fe, k, [])
    assert fe.safe_mode
    older = packet(fe, 0, 3)                          # a duplicate / reordered packet
    assert tick(fe, 8, [older]) == -1
    assert fe.safe_mode, "a packet Ba does not take must not end safe mode"
    p9 = packet(fe, 9, 3)
    assert tick(fe, 9, [p9]) == 9
    assert not fe.safe_mode
    np.testing.assert_array_equal(fe.u_a, p9.u[0])
    late = packet(fe, 10, 3)                          # generated at 10, arrives at 11
    assert tick(fe, 11, [late]) == 10
    np.testing.assert_array_equal(fe.u_a, late.u[1])
    for k in range(12, 20):
        tick(fe, k, [])
        assert fe.safe_mode == (k >= 10 + 3 + 2), k     # and again once it is played out


def test_buffer_exhaustion_alone_is_not_safe_mode_in_the_paper_setting():
    fe = front_end({"on_buffer_exhausted": False, "on_cloud_lost": True, "grace_ticks": 0,
                    "link_loss_s": 60.0})            # the silence rule is tested below
    p = packet(fe, 0, 2)
    tick(fe, 0, [p])
    for k in range(1, 100):
        tick(fe, k, [])
        assert not fe.safe_mode, k
        np.testing.assert_array_equal(fe.u_a, p.u[1])     # hold the last element


@pytest.mark.parametrize("on_cloud_lost", [True, False])
def test_cloud_lost_enters_safe_mode_once_ba_is_played_out(on_cloud_lost):
    fe = front_end({"on_buffer_exhausted": False, "on_cloud_lost": on_cloud_lost,
                    "grace_ticks": 2})
    tick(fe, 0, [packet(fe, 0, 5)])
    fe.cloud_lost = True                             # the liveliness token went at tick 1
    for k in range(1, 20):
        tick(fe, k, [])
        expect = on_cloud_lost and k >= 0 + 5 + 2    # the sequence is still played first
        assert fe.safe_mode == expect, f"k={k}: safe_mode {fe.safe_mode}"


def test_cloud_lost_before_any_packet_is_safe_mode_at_once():
    fe = front_end({"on_buffer_exhausted": False, "on_cloud_lost": True, "grace_ticks": 0})
    fe.cloud_lost = True
    tick(fe, 0, [])
    assert fe.safe_mode


# ------------------------------------------------------------------ the command
def _y(theta: float = 0.0, q: float = 0.0, phi: float = 0.0, p: float = 0.0) -> np.ndarray:
    y = np.zeros(N_MEASUREMENTS)
    y[Y_THETA], y[Y_Q], y[Y_PHI], y[Y_P] = theta, q, phi, p
    return y


def test_failsafe_command_at_trim_is_trim():
    fe = front_end({})
    trim_u = fe.ba.seq[0].copy()
    np.testing.assert_array_equal(fe.failsafe.command(_y(theta=_trim_theta())), trim_u)


def test_failsafe_signs_push_pitch_and_roll_back_on_the_plant():
    """Nose up -> more elevator, and more elevator pitches the plant nose-down; right wing
    down -> more aileron, and more aileron rolls the plant left (the TOML conventions)."""
    fe = front_end({})
    th0 = _trim_theta()
    trim_u = fe.ba.seq[0].copy()
    cmd_up = fe.failsafe.command(_y(theta=th0 + 0.05))
    cmd_qup = fe.failsafe.command(_y(theta=th0, q=0.2))
    cmd_right = fe.failsafe.command(_y(theta=th0, phi=0.1))
    cmd_pright = fe.failsafe.command(_y(theta=th0, p=0.5))
    assert cmd_up[ELEV] > trim_u[ELEV] and cmd_qup[ELEV] > trim_u[ELEV]
    assert cmd_right[AIL] > trim_u[AIL] and cmd_pright[AIL] > trim_u[AIL]
    for c in (cmd_up, cmd_qup, cmd_right, cmd_pright):
        assert c[THR] == trim_u[THR]
    x0 = fe.x.copy()
    x_e = fe.plant.step(x0, cmd_up)
    x_a = fe.plant.step(x0, cmd_right)
    x_t = fe.plant.step(x0, trim_u)
    assert x_e[Q] < x_t[Q], (x_e[Q], x_t[Q])          # pitch rate towards nose-down
    assert x_a[P] < x_t[P], (x_a[P], x_t[P])          # roll rate towards the left


def test_failsafe_command_respects_the_servo_limits():
    fe = front_end({})
    act = AF.actuators
    th0 = _trim_theta()
    for theta, phi in ((th0 + 3.0, 3.0), (th0 - 3.0, -3.0), (th0 + 3.0, -3.0)):
        u = fe.failsafe.command(_y(theta=theta, q=10 * np.sign(theta - th0), phi=phi,
                                   p=10 * np.sign(phi)))
        lim = act.position_max_rad if theta > th0 else act.position_min_rad
        assert u[ELEV] == lim
        assert u[AIL] == (act.position_max_rad if phi > 0 else act.position_min_rad)
        assert np.all(u[:THR] <= act.position_max_rad) and np.all(u[:THR] >= act.position_min_rad)


def test_safe_mode_brings_a_disturbed_aircraft_back_to_trim_attitude():
    """0.2 rad nose-up, 0.3 rad right wing down, no Cloud: back within 0.01 rad in 3 s;
    Ba holding trim instead leaves the roll growing."""
    th0 = _trim_theta()
    finals = {}
    for safe in (True, False):
        fe = front_end({"on_buffer_exhausted": False, "on_cloud_lost": safe,
                        "link_loss_s": 60.0}, {"initial_pitch_offset_rad": 0.2})
        fe.x[PHI] = 0.3
        fe.cloud_lost = True
        for k in range(150):
            tick(fe, k, [])
            assert fe.safe_mode == safe
        finals[safe] = (fe.x[THETA] - th0, fe.x[PHI])
    d_theta, phi = finals[True]
    assert abs(d_theta) < 0.01 and abs(phi) < 0.01, finals[True]
    assert abs(finals[False][1]) > 0.3, finals[False]


@pytest.mark.parametrize("paper_rules", [True, False])
def test_authenticated_silence_enters_safe_mode_after_link_loss_s(paper_rules):
    """Issue #8: whatever the other rules say (the paper's scenario turns them off), no
    control packet taken for failsafe.link_loss_s means safe mode, and a packet ends it."""
    rules = ({"on_buffer_exhausted": False, "on_cloud_lost": False} if paper_rules
             else {"on_buffer_exhausted": True, "grace_ticks": 200})
    fe = front_end({**rules, "link_loss_s": 0.5})
    assert fe.link_loss_ticks == 25
    first = 4
    for k in range(first + 40):
        tick(fe, k, [packet(fe, first, 10)] if k == first else [])
        want = k < first and k >= 25 - 1 or k >= first + 25
        assert fe.safe_mode == want, (k, fe.safe_mode)
    tick(fe, first + 40, [packet(fe, first + 40, 10)])
    assert not fe.safe_mode


def test_start_without_any_packet_is_a_silence_too():
    fe = front_end({"on_buffer_exhausted": False, "on_cloud_lost": False})
    for k in range(fe.link_loss_ticks):
        tick(fe, k, [])
        assert fe.safe_mode == (k == fe.link_loss_ticks - 1), k
