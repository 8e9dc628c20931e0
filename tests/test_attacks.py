"""Issue #8: a hostile client of the flight's router, as a real process, against a real
flight.  Every attack: nothing applied, counted under the right reason, the flight goes
on; in lockstep the attacked flight is the unattacked one, bit for bit.

These flights run with ``--no-tls`` (packets signed, links plain TCP): they test what
the packet layer does with bytes from a stranger who reached the router, which TLS and
the router's access control (#9, tests/test_tls.py) otherwise keep out."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from cloudwing.common.recorder import iter_file
from cloudwing.deploy.launch.stack import free_port, spawn, start_stack
from tests.distributed import cloudwing, collect, explain, wait_for_log
from tests.test_distributed import sim_states

pytestmark = [pytest.mark.zenoh, pytest.mark.slow]


def attack(port: int, plan: list[dict], run_dir: Path, hold_s: float = 0.0,
           ready: Path | None = None) -> subprocess.Popen:
    (run_dir / "plan.json").write_text(json.dumps(plan))
    with (run_dir / "attacker.log").open("w") as log:     # the child keeps its own copy
        return subprocess.Popen([sys.executable, "-m", "tests.attacker", "--connect",
                                 f"tcp/127.0.0.1:{port}", "--plan", str(run_dir / "plan.json"),
                                 "--out", str(run_dir / "sent.json"), "--hold-s", str(hold_s),
                                 *(["--ready", str(ready)] if ready else [])], stderr=log)


def fly_attacked(argv: list[str], timing: str, plan: list[dict], tmp_path: Path) -> dict:
    """The stack, then the attacker, and the UAV once the attacker's publishers are up:
    the attack starts with the flight, whose length (``argv``) must outlast it, which is
    checked (a lockstep flight goes as fast as the machine)."""
    port = free_port()
    traj = tmp_path / "uav.npz"
    st = start_stack(argv, timing, port, tmp_path, uav_extra=["--trajectory", str(traj)],
                     start_uav=False)
    ready = tmp_path / "attacker.ready"
    att = None
    try:
        att = attack(port, plan, tmp_path, ready=ready)
        end = time.monotonic() + 60
        while not ready.exists() and att.poll() is None and time.monotonic() < end:
            time.sleep(0.05)
        assert ready.exists(), (tmp_path / "attacker.log").read_text()
        st.start_uav()
        assert att.wait(120) == 0, (tmp_path / "attacker.log").read_text()
        rc = st.the_uav().proc.wait(180)
    finally:
        time.sleep(0.2)
        if att is not None:
            att.kill()
            att.wait(10)
        st.stop()
    res = collect(st, rc, traj)
    assert rc == 0, explain(res)
    out = json.loads((tmp_path / "sent.json").read_text())
    ticks = res["cloud"]["ticks"]                    # the whole flight's (rc 0)
    assert out["last_tick"] < ticks - 100, (
        f"the attack's last packet went out at about tick {out['last_tick']}, less than 100 "
        f"ticks before the flight's end ({ticks}): fly longer, or the counts below are of a "
        "partial attack")
    res["sent"] = out["sent"]
    return res


def recorded(path: Path, topic: str) -> int:
    return sum(1 for t, *_ in iter_file(path) if t == topic)


def errors_of(buckets: dict) -> int:
    from cloudwing.common.packets import DECODE_REASONS

    return sum(n for k, n in buckets.items() if k in DECODE_REASONS)


ARGV = ["--profile", "bernoulli30", "--seed", "4", "--duration-s", "60", "--no-tls"]


def test_strangers_packets_change_nothing_and_are_counted(tmp_path):
    """Forged control packets (on the UAV's key and on the relay's), packets signed with
    other keys, forged relay notices to both nodes, a sensor packet with tick 2^40 and a
    garbage flood, during one secure lockstep flight."""
    plan = [
        {"name": "ctl_uav", "what": "control", "key": "uav_rx", "count": 200},
        {"name": "ctl_relay", "what": "control", "key": "relay_control", "count": 200},
        {"name": "ctl_foreign", "what": "control", "key": "uav_rx", "sign": "foreign",
         "count": 50},
        {"name": "ctl_future", "what": "control", "key": "uav_rx", "sign": "foreign",
         "tick": "now+100", "count": 10},
        {"name": "notice_uav", "what": "notice", "key": "uav_rx", "channel": "control",
         "count": 50},
        {"name": "notice_cloud", "what": "notice", "key": "cloud_rx_sensor",
         "channel": "sensor", "sign": "foreign", "count": 50},
        {"name": "sensor_2e40", "what": "sensor", "key": "cloud_rx_sensor", "tick": 2**40,
         "count": 10},
        {"name": "sensor_relay", "what": "sensor", "key": "relay_sensor", "sign": "foreign",
         "count": 100},
        {"name": "flood_uav", "what": "garbage", "key": "uav_rx", "count": 2000,
         "rate_hz": 20000},
        {"name": "flood_cloud", "what": "garbage", "key": "cloud_rx_sensor", "count": 2000,
         "rate_hz": 20000},
        # payloads over a packet's 64 KiB: dropped before they are copied out of Zenoh
        {"name": "big_uav", "what": "garbage", "key": "uav_rx", "size": 1 << 20, "count": 20,
         "rate_hz": 200},
        {"name": "big_cloud", "what": "garbage", "key": "cloud_rx_sensor", "size": 1 << 20,
         "count": 20, "rate_hz": 200},
        {"name": "big_relay", "what": "garbage", "key": "relay_control", "size": 1 << 20,
         "count": 20, "rate_hz": 200},
    ]
    res = fly_attacked(ARGV, "lockstep", plan, tmp_path)
    sent = res["sent"]
    uav, cloud, relay = res["uav"], res["cloud"], res["relay"]
    got = uav["received_control"]
    # the UAV: every arrival in one bucket, the stranger's all rejected by the codec
    assert got["total"] == recorded(tmp_path / "uav.mcap", "/uav/rx/control"), got
    to_uav = sum(sent[n] for n in ("ctl_uav", "ctl_foreign", "ctl_future", "notice_uav",
                                   "flood_uav"))
    assert errors_of(got) == to_uav, got
    assert got["unsigned"] == sent["ctl_uav"] + sent["notice_uav"], got
    assert got["bad_mac"] == sent["ctl_foreign"] + sent["ctl_future"], got
    assert "out_of_window" not in got and uav["deadline_misses"] == 0
    assert uav["inbox_too_large"] == {"control": sent["big_uav"]}, uav["inbox_too_large"]
    assert cloud["inbox_too_large"] == {"uav1/sensor": sent["big_cloud"]}
    assert relay["inbox_too_large"] == {"uav1/control": sent["big_relay"]}
    # the Cloud
    s = cloud["received"]["sensor"]
    assert s["bad_mac"] == sent["notice_cloud"] and s["unsigned"] == sent["sensor_2e40"]
    assert errors_of(s) == sent["notice_cloud"] + sent["sensor_2e40"] + sent["flood_cloud"]
    assert cloud["published"] == 3000 and cloud["restarts"] == 0
    # the relay: a stranger's packets neither forwarded nor noticed
    rc, rs = relay["counts"]["control"], relay["counts"]["sensor"]
    assert rc["rejected_unsigned"] == sent["ctl_relay"], rc
    assert rs["rejected_bad_mac"] == sent["sensor_relay"], rs
    for c in (rc, rs):
        assert c["received"] == sum(v for k, v in c.items()
                                    if k not in ("received", "duplicated")), c
    # and the flight is the unattacked one, to the bit
    ref = sim_states("bernoulli30", 4, 60.0)
    assert float(np.max(np.abs(res["traj"]["state"] - ref))) == 0.0


def test_ticks_outside_the_window_cannot_move_a_node_s_time(tmp_path):
    """An insecure flight (the window is all that protects it): a control packet 100 ticks
    ahead, ticks of 2^40, a sensor packet 10^6 ticks ahead and forged future notices are
    refused before they touch any state; the Cloud keeps publishing every tick."""
    plan = [
        {"name": "ctl_ahead", "what": "control", "key": "uav_rx", "tick": "now+100",
         "count": 20},
        {"name": "ctl_2e40", "what": "control", "key": "uav_rx", "tick": 2**40, "count": 10},
        {"name": "notice_ahead", "what": "notice", "key": "uav_rx", "channel": "control",
         "tick": "now+1000", "count": 20},
        {"name": "sensor_ahead", "what": "sensor", "key": "cloud_rx_sensor",
         "tick": "now+1000000", "count": 20},
        {"name": "sensor_2e40", "what": "sensor", "key": "cloud_rx_sensor", "tick": 2**40,
         "count": 10},
    ]
    # 20 s: its plan is over some 100 ticks after the flight starts (fly_attacked checks)
    argv = [*ARGV[:-2], "20", "--insecure"]
    res = fly_attacked(argv, "lockstep", plan, tmp_path)
    sent, uav, cloud = res["sent"], res["uav"], res["cloud"]
    got, s = uav["received_control"], cloud["received"]["sensor"]
    assert got["out_of_window"] == sent["ctl_ahead"] + sent["notice_ahead"], got
    assert got["bad_field"] == sent["ctl_2e40"], got
    assert s["out_of_window"] == sent["sensor_ahead"], s
    assert s["bad_field"] == sent["sensor_2e40"], s
    assert cloud["published"] == 1000 and cloud["ticks"] == 1000
    assert (tmp_path / "cloud.mcap").stat().st_size < 1_700_000      # 1.1 MB here
    for node in ("uav", "cloud", "relay"):                # insecure says so on every start
        assert "WARNING: --insecure" in res[f"{node}_log"], node
    ref = sim_states("bernoulli30", 4, 20.0)
    assert float(np.max(np.abs(res["traj"]["state"] - ref))) == 0.0


def test_a_stranger_cannot_change_the_relay_s_profile(tmp_path):
    port = free_port()
    st = start_stack(["--profile", "lossless", "--duration-s", "8", "--no-tls"], "realtime",
                     port, tmp_path)
    other = tmp_path / "other_keys"
    assert cloudwing("keys", "--out", str(other)).returncode == 0
    try:
        wait_for_log(st.uav, "t =   5.0 s")
        ep = f"tcp/127.0.0.1:{port}"
        lossy = Path(__file__).parents[1] / "netem" / "profiles" / "bernoulli30.toml"
        for extra in (["--insecure"], ["--keys", str(other)]):
            out = cloudwing("relay", "set", "--profile", str(lossy), "--connect", ep, "--no-tls",
                            *extra)
            # refused; the stranger cannot even read the relay's signed answer
            assert out.returncode == 2 and "Traceback" not in out.stderr, out.stderr
        st.the_uav().proc.wait(60)
    finally:
        time.sleep(0.2)
        st.stop()
    relay = st.relay.result() if st.relay else None
    assert relay is not None and relay["profile_changes"] == []
    assert relay["control_requests_refused"] == {"unsigned": 1, "bad_mac": 1}
    assert relay["counts"]["control"].get("dropped", 0) == 0


@pytest.mark.realtime
def test_a_spoofed_cloud_token_does_not_delay_safe_mode(tmp_path):
    """A stranger holds a liveliness token on the Cloud's key; the real Cloud is killed:
    authenticated silence still brings safe mode within link_loss_s + 2 ticks."""
    port = free_port()
    traj = tmp_path / "uav.npz"
    st = start_stack(["--profile", "lossless", "--duration-s", "12", "--no-tls"], "realtime",
                     port, tmp_path, uav_extra=["--trajectory", str(traj)])
    att = None
    try:
        wait_for_log(st.uav, "t =   5.0 s")
        att = attack(port, [{"name": "token", "what": "alive", "node": "cloud"}], tmp_path,
                     hold_s=30.0)
        end = time.monotonic() + 30
        while not (tmp_path / "sent.json").exists():
            assert time.monotonic() < end and att.poll() is None, "the attacker did not start"
            time.sleep(0.05)
        assert st.cloud is not None
        st.cloud.proc.kill()                               # SIGKILL: no goodbye
        rc = st.the_uav().proc.wait(60)
    finally:
        if att is not None:
            att.kill()
        st.stop()
    res = collect(st, rc, traj)
    assert rc == 0, explain(res)
    t = res["traj"]
    taken = np.flatnonzero(np.diff(t["ba_tick"]) != 0) + 1     # ticks a new packet was taken
    last = int(taken[-1])
    safe = np.flatnonzero(t["safe_mode"] > 0)
    first_safe = int(safe[safe > last][0])
    assert first_safe - last <= 50 + 2, (last, first_safe)
    assert "Cloud gone" not in res["uav_log"]                  # the spoof held the token
    assert res["uav"]["safe_mode_ticks"] > 100


def test_two_flights_of_one_uav_id_share_a_router_and_a_replay_changes_nothing(tmp_path):
    """Flight B uses flight A's keys under another flight id (the operator reused them) and
    joins A's router with its own relay; an old recording is replayed into A.  Both fly
    exactly their in-process flights; A counts B's packets as another flight's."""
    a_dir, b_dir = tmp_path / "a", tmp_path / "b"
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    traj_a, traj_b = a_dir / "uav.npz", b_dir / "uav.npz"
    a = start_stack(["--profile", "bernoulli30", "--seed", "4", "--duration-s", "30", "--no-tls"],
                    "lockstep", port, a_dir, uav_extra=["--trajectory", str(traj_a)],
                    start_uav=False)
    keys = str(a_dir / "keys")
    b_argv = ["--profile", "bernoulli30", "--seed", "5", "--duration-s", "30", "--timing",
              "lockstep", "--connect", ep, "--keys", keys, "--flight-id", "12345", "--no-tls"]
    b_relay = spawn("relay", [*b_argv, "--mode", "client", "--listen",
                              f"tcp/127.0.0.1:{free_port()}"], b_dir)
    b_cloud = spawn("cloud", b_argv, b_dir)
    old = tmp_path / "old.mcap"
    assert cloudwing("sim", "--duration-s", "20", "--mcap", str(old), "--json"
                     ).returncode == 0
    try:
        time.sleep(1.0)
        # the replay first: it plays 20 s of packets for 10 s, over the flights, which
        # start a second later and end sooner
        replay = spawn("replay", [str(old), "--speed", "2", "--connect", ep, "--no-tls"],
                       tmp_path, summary=False).proc
        a.start_uav()
        b_uav = spawn("uav", [*b_argv, "--trajectory", str(traj_b)], b_dir)
        rc_a, rc_b = a.uav.proc.wait(240), b_uav.proc.wait(240)
        replay.kill()
    finally:
        time.sleep(0.2)
        a.stop()
        for n in (b_cloud, b_relay):
            n.stop()
    assert rc_a == 0 and rc_b == 0, explain(collect(a, rc_a, traj_a))
    for traj, seed in ((traj_a, 4), (traj_b, 5)):
        got = dict(np.load(traj))["state"]
        ref = sim_states("bernoulli30", seed, 30.0)
        assert float(np.max(np.abs(got - ref))) == 0.0, seed
    ra = a.relay.result() if a.relay else None
    ua = a.uav.result()
    assert ra is not None and ua is not None, explain(collect(a, rc_a, traj_a))
    assert ra["counts"]["sensor"].get("wrong_flight", 0) > 500, ra["counts"]
    assert ua["received_control"].get("wrong_flight", 0) > 500, ua["received_control"]
    # the replay overlapped the flight: its packets (from an insecure sim: unsigned) reached
    # A's UAV while it flew (the UAV's counts end with its flight), which refused them
    assert 0 < ua["received_control"].get("unsigned", 0) <= 1000, ua["received_control"]
