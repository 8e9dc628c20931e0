"""Issue #10: a hot-standby Cloud takes over when the primary is SIGKILLed mid-flight
(real processes, mutual TLS).  Exactly one Cloud commands at any tick: the UAV follows the
highest authenticated epoch, and the recorded epochs of the packets it took never overlap."""

from __future__ import annotations

import signal
import time
from pathlib import Path

import numpy as np
import pytest

from cloudwing.common.scenario import load_scenario
from cloudwing.deploy.launch.stack import free_port, spawn, start_stack
from tests.distributed import explain, wait_for_log
from tests.test_distributed import sim_states

SEED = ["--seed", "4"]


def fly_with_standby(tmp_path: Path, timing: str, duration: float, kill_at: str | None,
                     pause_standby: bool = False, profile: str = "bernoulli30"
                     ) -> tuple[dict, dict, np.ndarray]:
    port = free_port()
    argv = ["--profile", profile, *SEED, "--duration-s", str(duration)]
    traj = tmp_path / "uav.npz"
    st = start_stack(argv, timing, port, tmp_path, uav_extra=["--trajectory", str(traj)],
                     start_uav=False)
    ep = f"tls/127.0.0.1:{port}"
    standby = spawn("cloud", [*argv, "--timing", timing, "--connect", ep, "--standby",
                              "--keys", str(tmp_path / "keys")], tmp_path, name="standby")
    try:
        wait_for_log(standby, "hot standby")
        time.sleep(1.0)
        st.start_uav()
        if kill_at and pause_standby:     # the standby's own link goes quiet, not the primary
            wait_for_log(st.uav, kill_at)
            standby.proc.send_signal(signal.SIGSTOP)
            time.sleep(3.0)                # > the 1 s lease: the router drops its session
            standby.proc.send_signal(signal.SIGCONT)
        elif kill_at:
            wait_for_log(st.uav, kill_at)
            assert st.cloud is not None
            st.cloud.proc.send_signal(signal.SIGKILL)
        rc = st.uav.proc.wait(240)
    finally:
        time.sleep(0.2)
        standby.stop()
        st.stop()
    uav, sb = st.uav.result(), standby.result()
    assert rc == 0 and uav is not None and sb is not None, explain(
        {f"{n}_log": (tmp_path / f"{n}.log").read_text() for n in ("uav", "cloud", "relay")})
    return uav, sb, dict(np.load(traj))["state"]


@pytest.mark.zenoh
@pytest.mark.slow
def test_lockstep_failover_changes_nothing_in_the_flight(tmp_path):
    uav, sb, state = fly_with_standby(tmp_path, "lockstep", 30.0, "t =  10.0 s")
    e = uav["epochs"]
    assert set(e) == {"0", "1"} and e["0"]["last_tick"] < e["1"]["first_tick"], e
    assert sb["epoch"] == 1 and sb["took_over_at_tick"] is not None
    assert uav["safe_mode_ticks"] == 0 and uav["stalls"] == 0
    assert float(np.max(np.abs(state - sim_states("bernoulli30", 4, 30.0)))) == 0.0


@pytest.mark.realtime
@pytest.mark.zenoh
@pytest.mark.slow
@pytest.mark.parametrize("kill", [True, False])
def test_realtime_failover_within_n_b_ticks_without_safe_mode(tmp_path, kill):
    # a standby that never takes over: 8 s of flight show it as well as 20.  Lossless
    # links, so the gap between the primary's last applied packet and the standby's first
    # is the time from the death to the takeover (on 30 % loss a CI run's gap of 11 held
    # the primary's lost last packets too)
    uav, sb, _ = fly_with_standby(tmp_path, "realtime", 20.0 if kill else 8.0,
                                  "t =   5.0 s" if kill else None, profile="lossless")
    e = uav["epochs"]
    n_b = load_scenario("paper").mpc.n_b
    assert uav["safe_mode_ticks"] == 0, uav
    if not kill:                      # a standby that never takes over sends nothing
        assert set(e) == {"0"}, e
        return
    assert set(e) == {"0", "1"}, e
    gap = e["1"]["first_tick"] - e["0"]["last_tick"]
    assert 0 < gap <= n_b, e                          # never both, and Ba bridged the gap
    assert sb["took_over_at_tick"] is not None and sb["published"] > 0
    ref = uav["rmse_altitude_m"]
    from cloudwing.deploy.inprocess.loop import fly

    sc = load_scenario("paper").with_overrides(flight__duration_s=20.0,
                                               network__profile="lossless")
    lone = fly(sc, seed=4).metrics["rmse_altitude_m"]
    assert abs(ref - lone) <= 0.05 * lone, (ref, lone)


@pytest.mark.realtime
@pytest.mark.zenoh
@pytest.mark.slow
def test_a_standby_whose_own_link_drops_does_not_take_over(tmp_path):
    """Paused past its lease, the standby sees every token go at once: that is its own
    link, not the primary's death; the primary keeps command."""
    uav, sb, _ = fly_with_standby(tmp_path, "realtime", 13.0, "t =   5.0 s",
                                  pause_standby=True)
    assert set(uav["epochs"]) == {"0"}, uav["epochs"]
    assert sb["took_over_at_tick"] is None and sb["published"] == 0, sb
    assert uav["safe_mode_ticks"] == 0


def test_the_epoch_is_on_the_wire_only_when_set_and_the_uav_follows_the_highest():
    from cloudwing.common.auth import generate
    from cloudwing.common.packets import ControlPacket
    from cloudwing.common.transport import Arrival, ZenohOptions
    from cloudwing.uav_node.node import UavNode, UavNodeSettings

    keys = generate("uav1")
    cloud, uav_codec = keys.codec("cloud"), keys.codec("uav")

    def ctl(tick: int, epoch: int) -> bytes:
        p = ControlPacket.from_array("uav1", tick, tick * 20_000_000, 20_000_000,
                                     np.zeros((3, 4)))
        p.epoch = epoch
        return cloud.encode(p)
    assert uav_codec.decode(ctl(1, 0)).epoch == 0
    assert uav_codec.decode(ctl(1, 7)).epoch == 7
    assert len(ctl(1, 7)) > len(ctl(1, 0))            # epoch 0: the old bytes exactly
    sc = load_scenario("paper").with_overrides(flight__duration_s=1.0)
    node = UavNode(sc, 0, ZenohOptions(), UavNodeSettings(quiet=True), uav_codec)
    node.k = 5

    def arrive(raw: bytes) -> None:
        node.pump(Arrival("control", time.monotonic_ns(), time.time_ns(), raw))
    arrive(ctl(4, 0))                       # the primary's, held
    arrive(ctl(5, 1))                       # the standby took over: the primary's goes
    arrive(ctl(5, 0))                       # the primary again (partitioned, not dead)
    assert node.epoch == 1
    assert node.received() == {"superseded": 1, "old_epoch": 1, "pending": 1, "total": 3}
    assert [p.epoch for p, _ in node.control.take_all(5)] == [1]
