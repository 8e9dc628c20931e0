"""The fleet trunk (common/trunk.py): exact bytes through, bounded whatever arrives, and
only the fleet's certificates on its keys."""

from __future__ import annotations

import time

import msgpack
import pytest
from hypothesis import given
from hypothesis import strategies as st

from cloudwing.common.acl import router_acl
from cloudwing.common.trunk import (
    MAX_ENTRIES,
    MAX_TRUNK_BYTES,
    TRUNK_VERSION,
    WRITE_BYTES,
    TrunkError,
    TrunkWriter,
    pack,
    unpack,
)


class _Pub:
    def __init__(self) -> None:
        self.sent: list[bytes] = []

    def put(self, data: bytes) -> None:
        self.sent.append(data)


entries = st.lists(st.tuples(st.text("abc123", min_size=1, max_size=8),
                             st.sampled_from(["sensor", "ack", "control"]),
                             st.binary(max_size=200)), max_size=50)


@given(entries)
def test_a_trunk_gives_back_every_packet_exactly_and_in_order(es):
    writer = TrunkWriter(_Pub())
    lanes = {}
    for uid, ch, data in es:
        lanes.setdefault((uid, ch), writer.lane(uid, ch)).put(data)
    writer.flush()
    got = [e for t in writer.pub.sent for e in unpack(t)[0]]
    assert got == list(es)
    assert writer.sent == (1 if es else 0) and writer.entries == len(es)


def test_a_full_writer_puts_out_before_a_receiver_would_refuse_it():
    writer = TrunkWriter(_Pub())
    for i in range(MAX_ENTRIES + 5):
        writer.add("uav1", "ack", bytes([i % 256]))
    writer.flush()
    assert [len(unpack(t)[0]) for t in writer.pub.sent] == [MAX_ENTRIES, 5]
    big = TrunkWriter(_Pub())                 # by bytes too: 3 packets of 3 MiB, then junk
    for _ in range(3):
        big.add("uav1", "sensor", b"x" * (3 << 20))
    big.add("uav2", "sensor", b"x" * (WRITE_BYTES + 1))   # no trunk could carry it
    big.flush()
    assert [len(unpack(t)[0]) for t in big.pub.sent] == [2, 1]
    assert big.too_large == 1 and all(len(t) <= MAX_TRUNK_BYTES for t in big.pub.sent)


@given(entries, st.integers(1, 60))
def test_a_chunked_writer_puts_out_every_chunk_in_order(es, chunk):
    """Real time: the next process starts on a burst's first packets (CHUNK_ENTRIES)."""
    writer = TrunkWriter(_Pub(), chunk)
    for uid, ch, data in es:
        writer.add(uid, ch, data)
        assert len(writer.ids) < chunk          # a full chunk is out before the next add
    writer.flush()
    sizes = [len(unpack(t)[0]) for t in writer.pub.sent]
    assert sizes == [chunk] * (len(es) // chunk) + ([len(es) % chunk] if len(es) % chunk else [])
    assert [e for t in writer.pub.sent for e in unpack(t)[0]] == list(es)


@pytest.mark.parametrize("chunk", [0, -1, MAX_ENTRIES + 1])
def test_a_chunk_outside_a_trunk_s_limits_is_refused(chunk):
    with pytest.raises(ValueError, match="chunk"):
        TrunkWriter(_Pub(), chunk)


def _raw(ids, chs, pkts, version=TRUNK_VERSION):
    return msgpack.packb([version, ids, chs, pkts], use_bin_type=True)


@pytest.mark.parametrize("junk", [
    b"", b"\xc1", b"\x93\x01\x90\x90",                       # not msgpack; 3 items
    _raw([], [], [], version=TRUNK_VERSION + 1),                 # another version
    _raw(["u"], ["sensor"], []),                                 # lengths differ
    _raw(["u" * 300], ["ack"], [b"x"]),                          # a string past any id
    _raw(["u"] * (MAX_ENTRIES + 1), ["ack"] * (MAX_ENTRIES + 1), [b"x"] * (MAX_ENTRIES + 1)),
    msgpack.packb({"a": 1}),
    msgpack.packb([TRUNK_VERSION, [[]], [], []]),                # a fifth list
    b"\x91" * 4_000_000 + b"\x90",                              # 4 MB of nested lists
    b"\x94\x01\xdc\x1f\xff" + b"\x90" * 8191 + b"\x90\x90",       # 8191 lists in one
])
def test_anything_else_on_a_trunk_key_is_refused_with_a_reason(junk):
    with pytest.raises(TrunkError) as exc:
        unpack(junk)
    assert exc.value.reason == "malformed"


def test_a_bad_entry_costs_no_other_uav_its_packet():
    good = ("uav1", "sensor", b"\x02\x00")
    raw = _raw(["uav1", 7, "uav3", "uav4"], ["sensor", "ack", "lidar", "ack"],
               [good[2], b"x", b"y", "text"])
    assert unpack(raw) == ([good], 3)
    huge = _raw(["uav1", "uav2"], ["sensor", "sensor"], [good[2], b"x" * (1 << 20)])
    assert unpack(huge)[0][0] == good and len(unpack(huge)[0]) == 2   # its receiver refuses
    assert pytest.raises(TrunkError, unpack, b"\x90" * (MAX_TRUNK_BYTES + 1)).value.reason \
        == "too_large"


def test_pack_is_the_documented_layout():
    raw = pack(["uav1"], ["sensor"], [b"\x02\x00"])
    assert msgpack.unpackb(raw) == [TRUNK_VERSION, ["uav1"], ["sensor"], [b"\x02\x00"]]


def test_only_a_fleets_certificates_get_trunk_rules():
    def trunk_subjects(acl):
        return {s["id"]: s["cert_common_names"] for s in acl["subjects"]
                if s["id"].endswith("@_trunk")}
    assert trunk_subjects(router_acl(["uav1", "uav2"])) == {}     # a lone flight: none
    acl = router_acl(["uav1", "uav2"], {"cloud": ["cloud.fleet"], "uav": ["uav.fleet"]})
    assert trunk_subjects(acl) == {"cloud@_trunk": ["cloud.fleet"],
                                   "relay-cloud@_trunk": ["relay"],
                                   "uav@_trunk": ["uav.fleet"], "relay-uav@_trunk": ["relay"]}
    rules = {r["id"]: r for r in acl["rules"]}

    def grants(policy):
        return {(r["flows"][0], m, k) for p in acl["policies"] if p["id"] == policy
                for r in (rules[i] for i in p["rules"])
                for m in r["messages"] for k in r["key_exprs"]}
    # the shards read what the relay sends and write their own: never the other way round
    t = "cloudwing/_trunk"
    assert grants("cloud-_trunk") == {
        ("ingress", "put", f"{t}/cloud/tx/*"), ("egress", "declare_subscriber", f"{t}/cloud/tx/*"),
        ("ingress", "declare_subscriber", f"{t}/cloud/rx"), ("egress", "put", f"{t}/cloud/rx")}
    assert grants("relay-uav-_trunk") == {
        ("ingress", "put", f"{t}/uav/rx"), ("egress", "declare_subscriber", f"{t}/uav/rx"),
        ("ingress", "declare_subscriber", f"{t}/uav/tx/*"), ("egress", "put", f"{t}/uav/tx/*")}


@pytest.mark.zenoh
@pytest.mark.slow
def test_in_a_trunked_fleet_only_the_fleets_certificates_reach_the_trunk(tmp_path):
    """Relay, Cloud and emulator with trunks over mutual TLS, the fleet's access control:
    a UAV's own certificate and a lone Cloud's (cloud.uav1) can neither read a trunk nor
    put on one; the fleet's certificates read theirs (so the test can fail).  Both UAVs
    fly their sim to the bit, and no end saw a trunk it could not unpack."""
    import json
    import subprocess

    import numpy as np

    from cloudwing.deploy.cli.fleet_keys import fleet_ids, make_fleet_dir
    from cloudwing.deploy.launch.stack import free_port, spawn, wait_port
    from tests.distributed import wait_for_log
    from tests.test_attacks import sim_states
    from tests.test_tls import intruder, result

    keys = tmp_path / "keys"
    make_fleet_dir(keys, fleet_ids(2), keep_ca_key=False)
    port = free_port()
    ep = f"tls/127.0.0.1:{port}"
    sc = ["--timing", "lockstep", "--duration-s", "10", "--profile", "bernoulli30",
          "--seed", "3", "--no-record"]
    nodes = [spawn("relay", [*sc, "--fleet", str(keys), "--listen", ep, "--trunk",
                             "--trunk-uavs"], tmp_path)]
    procs: dict[str, subprocess.Popen] = {}
    until = tmp_path / "flown"
    try:
        wait_port("127.0.0.1", port)
        nodes.append(spawn("cloud", [*sc, "--fleet", str(keys), "--connect", ep, "--trunk"],
                           tmp_path))
        wait_for_log(nodes[1], "waiting for sensors")
        t = "cloudwing/_trunk"
        junk = [{"name": f"{side}_{d}", "op": "put", "key": f"{t}/{side}/{d}", "count": 30}
                for side in ("cloud", "uav") for d in ("rx", "tx/evil")]
        look = [{"name": "rx", "op": "subscribe", "key": f"{t}/cloud/rx"},
                {"name": "uav_rx", "op": "subscribe", "key": f"{t}/uav/rx"},
                {"name": "all", "op": "subscribe", "key": f"{t}/**"}]
        procs["own"] = intruder("own", ep, keys / "uav1", "uav", tmp_path, [*look, *junk],
                                ready=str(tmp_path / "own.ready"), until=str(until))
        procs["lone"] = intruder("lone", ep, keys / "uav1", "cloud", tmp_path,
                                 [*look, *junk], ready=str(tmp_path / "lone.ready"),
                                 until=str(until))
        procs["fleet"] = intruder("fleet", ep, keys, "cloud", tmp_path, look[:1],
                                  ready=str(tmp_path / "fleet.ready"), until=str(until))
        procs["lab"] = intruder("lab", ep, keys, "uav", tmp_path, look[1:2],
                                ready=str(tmp_path / "lab.ready"), until=str(until))
        end = time.monotonic() + 60
        while not all((tmp_path / f"{n}.ready").exists() for n in procs):
            assert time.monotonic() < end and all(p.poll() is None for p in procs.values())
            time.sleep(0.05)
        uav = spawn("uav", [*sc, "--fleet", str(keys), "--connect", ep, "--trajectory",
                            str(tmp_path / "traj"), "--trunk"], tmp_path, name="uavs")
        nodes.append(uav)
        assert uav.proc.wait(300) == 0, uav.log.read_text()[-2000:]
        until.write_text("done\n")
        got = {n: result(p, n, tmp_path) for n, p in procs.items()}
    finally:
        until.write_text("done\n")
        for n in reversed(nodes):
            n.stop()
        for p in procs.values():
            if p.poll() is None:
                p.kill()
    assert got["own"]["received"] == {"rx": 0, "uav_rx": 0, "all": 0}, got
    assert got["lone"]["received"] == {"rx": 0, "uav_rx": 0, "all": 0}, got
    assert got["fleet"]["received"]["rx"] > 100, got        # the trunks did flow
    assert got["lab"]["received"]["uav_rx"] > 100, got
    for role in ("relay", "cloud", "uavs"):
        summary = json.loads((tmp_path / f"{role}.summary.json").read_text())["fleet"]
        assert summary[0]["trunk"]["dropped"] == {}, summary[0]["trunk"]
        assert summary[0]["trunk"]["entries_sent"] > 0
    for i, u in enumerate(("uav1", "uav2")):
        got_states = dict(np.load(tmp_path / "traj" / f"{u}.npz"))["state"]
        assert float(np.max(np.abs(got_states - sim_states("bernoulli30", 3 + i, 10.0)))) \
            == 0.0, u



@pytest.mark.zenoh
@pytest.mark.slow
@pytest.mark.parametrize("relay_trunk", [True, False])
def test_a_cloud_whose_trunk_flag_differs_from_the_relays_says_so(tmp_path, relay_trunk):
    """The relay with --trunk and the Cloud without (and the other way round): nothing
    reaches the Cloud, which says after SILENT_HINT_S what to change instead of waiting
    in silence."""
    from cloudwing.deploy.cli.fleet_keys import fleet_ids, make_fleet_dir
    from cloudwing.deploy.launch.stack import free_port, spawn, wait_port
    from tests.distributed import wait_for_log

    keys = tmp_path / "keys"
    make_fleet_dir(keys, fleet_ids(2), keep_ca_key=False)
    port = free_port()
    ep = f"tls/127.0.0.1:{port}"
    sc = ["--timing", "lockstep", "--duration-s", "10", "--no-record"]
    relay = ["--trunk"] if relay_trunk else []
    cloud = [] if relay_trunk else ["--trunk"]
    nodes = [spawn("relay", [*sc, "--fleet", str(keys), "--listen", ep, *relay], tmp_path)]
    try:
        wait_port("127.0.0.1", port)
        nodes.append(spawn("cloud", [*sc, "--fleet", str(keys), "--connect", ep, *cloud],
                           tmp_path))
        wait_for_log(nodes[1], "waiting for sensors")
        nodes.append(spawn("uav", [*sc, "--fleet", str(keys), "--connect", ep], tmp_path,
                           name="uavs"))
        wait_for_log(nodes[1], "must agree on trunks", timeout_s=60)
    finally:
        for n in reversed(nodes):
            n.stop()
    said = nodes[1].log.read_text()
    assert f"this Cloud {'has no' if relay_trunk else 'has'} --trunk" in said, said[-1500:]
    assert "uav1, uav2 and the relay are up" in said, said[-1500:]

def test_a_session_reassembles_a_trunk_but_not_a_gigabyte():
    from cloudwing.common.transport import MAX_MESSAGE_BYTES, ZenohOptions
    from cloudwing.common.trunk import MAX_TRUNK_BYTES, WRITE_BYTES

    assert WRITE_BYTES < MAX_TRUNK_BYTES < MAX_MESSAGE_BYTES
    conf = ZenohOptions(connect=("tcp/127.0.0.1:7447",)).config()
    assert int(conf.get_json("transport/link/rx/max_message_size")) == MAX_MESSAGE_BYTES


def test_the_silence_hint_counts_from_when_uav_relay_and_commander_are_all_up():
    """Not a silence: a UAV that starts late, or a standby whose primary is not up yet
    (the UAV waits for it); one: all three up for SILENT_HINT_S with no packet."""
    from types import SimpleNamespace

    from cloudwing.cloud_node.node import SILENT_HINT_S, CloudNode, CloudNodeSettings
    from cloudwing.common.transport import Arrival

    node = CloudNode.__new__(CloudNode)          # only what _silent reads
    said: list[str] = []
    node.say = said.append
    node.s = CloudNodeSettings(fleet=True, trunk=True, quiet=True)
    f = SimpleNamespace(uav_id="uav1", alive={"uav": True, "relay": True, "cloud": False})
    node.flights = {"uav1": f}
    wait = int(SILENT_HINT_S * 1e9)
    t = 10**12
    since = node._silent(0, None, t)                     # no commander yet: no clock
    assert since == t
    assert node._silent(since, None, t + 5 * wait) == t + 5 * wait and not said
    f.alive["cloud"] = True                              # the primary comes up
    since = t + 5 * wait
    assert node._silent(since, None, since + wait - 1) == since and not said
    assert node._silent(since, None, since + wait) is None
    assert len(said) == 1 and "this Cloud has --trunk" in said[0], said
    packet = Arrival(("uav1", "sensor"), 0, 0, b"")
    assert node._silent(since, packet, since + 2 * wait) is None    # a packet: done
    assert len(said) == 1
