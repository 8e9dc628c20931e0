"""Issue #4: UAV, Cloud and relay as real OS processes over real Zenoh sessions."""

from __future__ import annotations

import json
import re
import time

import numpy as np
import pytest

from cloudwing.common.packets import Codec, ControlPacket, SensorPacket
from cloudwing.common.scenario import load_scenario
from cloudwing.common.transport import ZenohNode, ZenohOptions, rx_key
from cloudwing.deploy.inprocess import fly
from cloudwing.deploy.launch.stack import free_port, spawn, start_stack
from cloudwing.deploy.launch.zygote import SPAWN_ENV
from cloudwing.netem.profile import ChannelFates, load_profile
from tests.distributed import (
    cloudwing,
    collect,
    explain,
    fifo_permitted,
    flight_of,
    fly_distributed,
    wait_for_log,
)

pytestmark = [pytest.mark.zenoh, pytest.mark.slow]   # every test flies real processes


def longest_zero_run(a: np.ndarray) -> tuple[int, int]:
    best, best_start, cur, cur_start = 0, 0, 0, 0
    for i, v in enumerate(a.tolist()):
        if v == 0:
            if cur == 0:
                cur_start = i
            cur += 1
            if cur > best:
                best, best_start = cur, cur_start
        else:
            cur = 0
    return best_start, best


def sim_states(profile: str | None, seed: int, duration: float, **over) -> np.ndarray:
    net = {"network__profile": profile} if profile else {}
    sc = load_scenario("paper").with_overrides(flight__duration_s=duration, **net, **over)
    return fly(sc, seed=seed, stop_when_diverged=False).record.trimmed()["state"]


@pytest.mark.parametrize(("profile", "spawn"), [("bernoulli30", "fork"), ("ge_bursty", "fork"),
                                                ("wifi_jitter", "exec")])
def test_lockstep_over_zenoh_is_identical_to_the_in_process_flight(tmp_path, monkeypatch,
                                                                   profile, spawn):
    """Nodes forked by the launcher's fork server, and exec'd as a user starts them."""
    if spawn == "exec":
        monkeypatch.setenv(SPAWN_ENV, "exec")
    argv = ["--profile", profile, "--seed", "3", "--duration-s", "20"]
    res = fly_distributed(argv, "lockstep", tmp_path)
    assert res["rc"] == 0, explain(res)
    assert set(res["execed"].values()) == {spawn == "exec"}
    ref = sim_states(profile, 3, 20.0)
    got = res["traj"]["state"]
    assert got.shape == ref.shape == (1000, 16)
    diff = float(np.max(np.abs(got - ref)))
    assert diff == 0.0, f"max |lockstep - sim| = {diff}"
    assert res["uav"]["stalls"] == 0 and res["cloud"]["stalls"] == 0


@pytest.mark.skipif(not fifo_permitted(), reason="SCHED_FIFO not permitted here")
def test_lockstep_in_sched_fifo_is_still_the_sim(tmp_path):
    """--rt-priority (issue #13) puts every node's threads in SCHED_FIFO; the flight is
    the sim's, bit for bit.  The stack is held to one core, and flies 2 s (about half a
    second of wall time), so its real-time class takes little from the other test
    workers' real-time flights."""
    import os

    cpus = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {max(cpus)})      # the launcher's cores are its nodes'
    try:
        res = fly_distributed(["--profile", "bernoulli30", "--seed", "3", "--duration-s",
                               "2", "--rt-priority", "10"], "lockstep", tmp_path)
    finally:
        os.sched_setaffinity(0, cpus)
    assert res["rc"] == 0, explain(res)
    for node in ("uav", "cloud", "relay"):
        summary = res[node][0] if isinstance(res[node], list) else res[node]
        assert summary["scheduling"] == "fifo 10", (node, summary.get("scheduling"))
    got, ref = res["traj"]["state"], sim_states("bernoulli30", 3, 2.0)
    assert got.shape == ref.shape == (100, 16)
    assert float(np.max(np.abs(got - ref))) == 0.0


def test_relay_makes_exactly_the_models_decisions(tmp_path):
    res = fly_distributed(["--profile", "bernoulli30", "--seed", "5", "--duration-s", "10"],
                          "lockstep", tmp_path)
    assert res["rc"] == 0, explain(res)
    fates = ChannelFates(load_profile("bernoulli30").control, 5, "control")
    expected = np.array([0 if fates.decide(k).lost else 1 for k in range(500)])
    np.testing.assert_array_equal(res["traj"]["on_time"], expected)
    counts = res["relay"]["counts"]
    assert counts["control"]["dropped"] == int((expected == 0).sum())
    s_fates = ChannelFates(load_profile("bernoulli30").sensor, 5, "sensor")
    s_lost = sum(s_fates.decide(k).lost for k in range(500))
    assert counts["sensor"]["dropped"] == s_lost
    assert res["cloud"]["sensor_received"] == 500 - s_lost


@pytest.mark.realtime
def test_realtime_flight_at_zero_loss_meets_its_deadlines(tmp_path):
    res = fly_distributed(["--loss-rate", "0", "--duration-s", "10"], "realtime", tmp_path)
    assert res["rc"] == 0, explain(res)
    u = res["uav"]
    assert u["ticks"] == 500
    # on a quiet machine ~0 (bench/bench_distributed.py measures it); the bound only has to
    # catch a loop that misses as a rule, and hold while the CI machine is busy
    assert u["deadline_miss_rate"] < 0.25, u
    assert u["latency_sensor_to_actuator_us_p50"] is not None
    # the Cloud flies the UAV's ticks, not on after them until the UAV's token goes (the
    # demo's "sensor drops (at the Cloud)" counted those ticks as misses: 4.4 %, lossless)
    assert 490 <= res["cloud"]["ticks"] <= 500 and res["cloud"]["published"] <= 500


def test_malformed_packets_are_counted_and_change_nothing(tmp_path):
    """Garbage on both rx keys during a (secure) lockstep flight: counted by reason, and
    checked in the order the codec checks (the unsigned ones are refused before parsing),
    trajectory still exact."""
    port = free_port()
    traj = tmp_path / "uav.npz"
    # plain TCP (--no-tls): the injector is a stranger who reached the router (#9 keeps
    # strangers off a TLS router: tests/test_tls.py)
    argv = ["--profile", "bernoulli30", "--seed", "2", "--duration-s", "30", "--no-tls"]
    st = start_stack(argv, "lockstep", port, tmp_path, uav_extra=["--trajectory", str(traj)])
    bad = [b"", b"\x00\x01", b"not msgpack at all" * 3,
           Codec(0, None).encode(ControlPacket("uav1", 7, 0, (0,),
                                                ((float("nan"), 0.0, 0.0, 0.5),))),
           Codec(0, None).encode(SensorPacket("uav1", 7, 0, (float("inf"),) * 11))]
    bad.append(bad[3][:-1] + bytes([bad[3][-1] ^ 1]))          # bad CRC
    bad.append(b"\xff" * 70000)                                 # oversized
    inj = ZenohNode("injector", "uav1", ZenohOptions(mode="client",
                                                     connect=(f"tcp/127.0.0.1:{port}",)),
                    flight_of(tmp_path)).open()
    try:
        inj.watch_alive(("uav",))
        end = time.monotonic() + 30
        while not inj.alive["uav"] and time.monotonic() < end:
            inj.get(0.05)
        assert inj.alive["uav"], "the UAV never came up"
        pub_u = inj.publisher(rx_key("uav1", "control"), block=True)   # count them all
        pub_c = inj.publisher(rx_key("uav1", "sensor"), block=True)
        while not (pub_u.matching_status.matching and pub_c.matching_status.matching):
            assert time.monotonic() < end, "the nodes' subscribers never matched"
            time.sleep(0.01)
        for _ in range(3):
            for b in bad:
                pub_u.put(b)
                pub_c.put(b)
                time.sleep(0.005)
        time.sleep(0.5)
        assert st.uav is not None and st.uav.proc.poll() is None, \
            "the flight ended before the garbage was all in: it can no longer be counted"
    finally:
        inj.close()
    try:
        assert st.uav is not None
        rc = st.uav.proc.wait(180)
    finally:
        time.sleep(0.2)
        st.stop()
    res = collect(st, rc, traj)
    assert rc == 0, explain(res)
    for node, key in (("uav", "control"), ("cloud", "uav1/sensor")):
        errs = res[node]["decode_errors"]
        assert sum(errs.values()) == 3 * (len(bad) - 1), (node, errs)
        assert errs == {"too_short": 6, "bad_version": 3, "unsigned": 6, "bad_crc": 3}, errs
        # the oversized one never reached the decoder: refused before it was copied
        assert res[node]["inbox_too_large"] == {key: 3}, res[node]["inbox_too_large"]
    ref = sim_states("bernoulli30", 2, 30.0)
    assert float(np.max(np.abs(res["traj"]["state"] - ref))) == 0.0


def test_packets_arriving_before_the_flight_are_counted_not_dropped(tmp_path):
    """The UAV waits for its peers: what reaches it meanwhile is decoded and counted."""
    port = free_port()
    uav = spawn("uav", ["--duration-s", "0.5", "--timing", "realtime", "--mode", "peer",
                        "--listen", f"tcp/127.0.0.1:{port}", "--wait-for-peers-s", "4",
                        "--no-tls"],
                tmp_path)
    bad = [b"", b"\x00\x01", b"\xff" * 70000]
    inj = ZenohNode("injector", "uav1", ZenohOptions(mode="peer",
                                                     connect=(f"tcp/127.0.0.1:{port}",)),
                    flight_of(tmp_path))
    try:
        end = time.monotonic() + 30
        while True:                      # the UAV's port opens a moment after its start
            try:
                inj.open()
                break
            except Exception:
                assert time.monotonic() < end, "the UAV never listened"
                time.sleep(0.1)
        inj.watch_alive(("uav",))
        while not inj.alive["uav"]:
            assert time.monotonic() < end, "the UAV never came up"
            inj.get(0.05)
        pub = inj.publisher(rx_key("uav1", "control"), block=True)
        while not pub.matching_status.matching:
            assert time.monotonic() < end, "the UAV's subscriber never matched"
            time.sleep(0.01)
        for b in bad:
            pub.put(b)
        time.sleep(0.3)
    finally:
        inj.close()
    try:
        rc = uav.proc.wait(60)
    finally:
        uav.stop()
    res = uav.result()
    assert rc == 0 and res is not None, (tmp_path / "uav.log").read_text()[-2000:]
    assert res["decode_errors"] == {"too_short": 2}, res["decode_errors"]
    assert res["inbox_too_large"] == {"control": 1}, res    # refused before it was copied


def test_profile_changes_while_flying(tmp_path):
    port = free_port()
    # long enough that the change lands mid-flight even when each CLI call takes seconds
    st = start_stack(["--profile", "lossless", "--duration-s", "14"], "realtime", port, tmp_path)
    try:
        wait_for_log(st.uav, "t =   5.0 s")
        ep = f"tls/127.0.0.1:{port}"            # secure: the operator's certificate and key
        keys = str(tmp_path / "keys")           # came with the run's
        ok = cloudwing("relay", "set", "--profile", "bernoulli30", "--connect", ep,
                       "--keys", keys)
        assert ok.returncode == 0, ok.stderr
        assert "bernoulli30" in ok.stdout
        bad = cloudwing("relay", "set", "--profile", str(tmp_path / "missing.toml"),
                        "--connect", ep, "--keys", keys)
        assert bad.returncode == 2 and "Traceback" not in bad.stderr
        status = cloudwing("relay", "status", "--connect", ep, "--keys", keys)
        assert status.returncode == 0 and "delivered" in status.stdout
        assert st.uav is not None
        st.uav.proc.wait(60)
    finally:
        time.sleep(0.2)
        st.stop()
    relay = st.relay.result() if st.relay else None
    assert relay is not None
    assert [c["to"] for c in relay["profile_changes"]] == ["bernoulli30"]
    assert relay["counts"]["control"].get("dropped", 0) > 20      # only after the change
    assert "profile changed while flying" in (tmp_path / "relay.log").read_text()


@pytest.mark.parametrize("timing", [pytest.param("realtime", marks=pytest.mark.realtime),
                                    "lockstep"])
def test_flight_survives_a_relay_restart(tmp_path, timing):
    port = free_port()
    traj = tmp_path / "uav.npz"
    dur = "16" if timing == "realtime" else "400"
    st = start_stack(["--loss-rate", "0", "--duration-s", dur], timing, port, tmp_path,
                     uav_extra=["--trajectory", str(traj)])
    try:
        wait_for_log(st.uav, "t =   5.0 s")          # flying, whatever start-up took
        assert st.relay is not None
        st.relay.stop()
        time.sleep(2.0)
        st.relay = spawn("relay", ["--loss-rate", "0", "--timing", timing, "--listen",
                                   f"tls/127.0.0.1:{port}"], tmp_path, name="relay2")
        assert st.uav is not None
        if timing == "lockstep":
            time.sleep(8.0)
            st.uav.stop()            # SIGINT: the UAV ends its flight cleanly, trajectory saved
        rc = st.uav.proc.wait(120)
    finally:
        time.sleep(0.2)
        st.stop()
    res = collect(st, rc, traj)
    assert rc == 0, explain(res)
    ack = res["traj"]["on_time"]
    start, length = longest_zero_run(ack)
    assert length > 10, "the outage should have cost control packets"
    after = ack[start + length:]
    # as well as before the outage: a busy machine misses deadlines on both sides of it
    # (two competing busy loops: 68 % before, 67 % after), a link that is not back misses all
    before = ack[:start]
    assert len(after) > 100 and len(before) > 100
    assert after.mean() > max(0.3, 0.8 * before.mean()), "control must resume after the restart"
    if timing == "realtime":
        assert len(ack) == 800


@pytest.mark.realtime
def test_cloud_loss_triggers_safe_mode_and_a_new_cloud_resumes(tmp_path):
    port = free_port()
    traj = tmp_path / "uav.npz"
    argv = ["--loss-rate", "0", "--duration-s", "18", "--set", "failsafe.on_buffer_exhausted=true"]
    st = start_stack(argv, "realtime", port, tmp_path, uav_extra=["--trajectory", str(traj)])
    try:
        wait_for_log(st.uav, "t =   5.0 s")
        assert st.cloud is not None
        st.cloud.proc.kill()                               # no goodbye: SIGKILL
        st.cloud.proc.wait(5)
        time.sleep(3.0)
        st.extra.append(spawn("cloud", [*argv, "--timing", "realtime", "--connect",
                                        f"tls/127.0.0.1:{port}"], tmp_path, name="cloud2"))
        assert st.uav is not None
        rc = st.uav.proc.wait(60)
    finally:
        time.sleep(0.2)
        st.stop()
    res = collect(st, rc, traj)
    assert rc == 0, explain(res)
    t = res["traj"]
    ack, safe, ba_tick = t["on_time"], t["safe_mode"].astype(bool), t["ba_tick"]
    first_safe = int(np.argmax(safe))
    assert safe.any(), "the UAV never entered safe mode"
    last_packet = int(ba_tick[first_safe])
    n_b = load_scenario("paper").mpc.n_b
    assert first_safe - last_packet <= n_b + 2, (first_safe, last_packet)
    assert first_safe - last_packet >= n_b, "safe mode only once Ba has played out"
    # the new Cloud feeds Ba: over the last 100 ticks no safe mode, and Ba always holds a
    # sequence younger than N_B.  Real time: late packets under load are allowed (a
    # loaded CI machine once had 62 of those 100 late, against 2 % before the kill, while
    # the other worker's tests ran); a link that is not back has none on time
    k = np.arange(len(ack))
    assert not safe[-100:].any(), "a new Cloud must take over"
    assert np.all((k - ba_tick)[-100:] < n_b), "Ba must be fed by the new Cloud"
    assert ack[-100:].mean() > 0.3, "a new Cloud must take over"
    assert np.all(np.isfinite(t["state"]))


def test_the_demo_flies_secure_by_default_and_reports(tmp_path):
    """`cloudwing demo`, as a newcomer runs it (short): fresh keys, three processes, a
    summary with every control packet accounted, recordings and plots."""
    out = cloudwing("demo", "--duration-s", "4", "--out", str(tmp_path), timeout=180)
    assert out.returncode == 0, out.stderr[-3000:] + out.stdout[-2000:]
    assert "fresh keys" in out.stdout and "flight summary" in out.stdout
    assert (tmp_path / "keys" / "link.key").exists()
    assert (tmp_path / "keys" / "tls" / "uav.pem").exists()
    # the CA's key issued the demo's certificates and was forgotten: no node's directory
    assert not (tmp_path / "keys" / "tls" / "ca-key.pem").exists()
    for node in ("cloud", "relay"):
        log = (tmp_path / f"{node}.log").read_text()
        assert "WARNING: --insecure" not in log and "mutual TLS" in log, node
    uav = json.loads((tmp_path / "uav.summary.json").read_text())
    rc = uav["received_control"]
    assert rc["total"] == sum(v for k, v in rc.items() if k != "total") > 0
    assert set(rc) <= {"used", "used_late", "displaced", "total"}, rc  # nothing hostile
    assert (tmp_path / "report" / "altitude.png").exists()


def test_a_node_started_before_its_router_waits_for_it_and_says_so(tmp_path):
    """Issue #11: on several hosts the order of starting should not matter."""
    from cloudwing.deploy.launch.stack import ensure_keys, free_port, spawn

    port = free_port()
    ep = f"tls/127.0.0.1:{port}"
    keys = str(ensure_keys(tmp_path))
    argv = ["--profile", "lossless", "--duration-s", "5", "--timing", "lockstep", "--keys",
            keys, "--no-record"]
    traj = tmp_path / "uav.npz"
    uav = spawn("uav", [*argv, "--connect", ep, "--trajectory", str(traj)], tmp_path)
    others = []
    try:
        wait_for_log(uav, "waiting for the router at " + ep)
        others = [spawn("relay", [*argv, "--listen", ep], tmp_path),
                  spawn("cloud", [*argv, "--connect", ep], tmp_path)]
        assert uav.proc.wait(120) == 0, (tmp_path / "uav.log").read_text()[-2000:]
    finally:
        for n in [uav, *others]:
            n.stop()
    assert float(np.max(np.abs(dict(np.load(traj))["state"]
                               - sim_states("lossless", 0, 5.0)))) == 0.0


def test_a_node_whose_router_never_comes_says_so_in_one_line(tmp_path):
    """A newcomer's check: after its wait the node ended with Zenoh's raw error (a Rust
    source path); now one line names the endpoint and what to do."""
    from cloudwing.deploy.launch.stack import free_port

    ep = f"tcp/127.0.0.1:{free_port()}"
    out = cloudwing("uav", "--insecure", "--connect", ep, "--wait-for-router-s", "1",
                    "--duration-s", "1", "--no-record", timeout=60)
    assert out.returncode == 2 and "Traceback" not in out.stderr, out.stderr
    last = out.stderr.strip().splitlines()[-1]
    assert f"'{ep}' no router answered within 1 s" in last and ".rs" not in last, last


def test_free_ports_come_from_outside_the_ephemeral_range_and_are_free(monkeypatch):
    import socket

    from cloudwing.deploy.launch import stack
    taken = socket.socket()
    taken.bind(("127.0.0.1", 0))
    held = taken.getsockname()[1]
    try:
        ports = [free_port() for _ in range(20)]
        assert all(stack.PORT_RANGE[0] <= p < stack.PORT_RANGE[1] for p in ports)
        # a port already bound is passed over, never handed out
        picks = iter([held, held, ports[0]])
        monkeypatch.setattr(stack.random.SystemRandom, "randrange",
                            lambda self, a, b: next(picks))
        assert free_port() == ports[0]
    finally:
        taken.close()


def test_a_uav_whose_peers_never_come_says_what_it_waits_for_and_stops(tmp_path):
    """A UAV started before its relay and Cloud (several hosts) says every 5 s which of
    them it is still waiting for, and a lockstep one stops after --wait-for-peers-s with
    one line naming them and the flag (no traceback)."""
    port = free_port()
    out = cloudwing("uav", "--insecure", "--mode", "peer", "--listen",
                    f"tcp/127.0.0.1:{port}", "--timing", "lockstep", "--duration-s", "1",
                    "--wait-for-peers-s", "6", "--no-record", timeout=60)
    assert out.returncode != 0 and "Traceback" not in out.stderr, out.stderr
    assert re.search(r"still waiting for the relay and the Cloud \(\d+ s of 6 s, "
                     r"--wait-for-peers-s\)", out.stderr), out.stderr
    last = out.stderr.strip().splitlines()[-1]
    assert last.endswith("error: the relay and the Cloud not alive after 6 s "
                         "(--wait-for-peers-s)"), last
