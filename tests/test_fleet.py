"""Issue #10, first part: one Cloud process and one relay serve a fleet (real processes,
mutual TLS, the fleet's access control); in lockstep each UAV flies exactly its sim."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader

from cloudwing.common.acl import router_acl
from cloudwing.common.errors import ConfigError
from cloudwing.deploy.cli.fleet_keys import fleet_ids, load_fleet, make_fleet_dir, select
from tests.distributed import cloudwing
from tests.test_attacks import sim_states

ROOT = Path(__file__).parents[1]


def _start_shards(tmp_path: Path, keys: Path, sc: list[str], shards: int,
                  nodes: list, trunk: bool = True) -> tuple[Any, str]:
    """A relay, ``shards`` Cloud shards and one emulator of the fleet in ``keys``, flying
    ``sc`` in lockstep from 5 s of flight on; every process is appended to ``nodes`` (the
    caller stops them).  ``trunk``: relay and shards exchange trunks (common/trunk.py),
    else one message per packet on each UAV's keys.  (the emulator, the router's
    endpoint)"""
    from cloudwing.deploy.launch.stack import free_port, spawn, wait_port
    from tests.distributed import wait_for_log

    port = free_port()
    ep = f"tls/127.0.0.1:{port}"
    tr = ["--trunk"] if trunk else []
    nodes.append(spawn("relay", [*sc, "--fleet", str(keys), "--listen", ep, *tr], tmp_path))
    wait_port("127.0.0.1", port)
    for i in range(1, shards + 1):
        nodes.append(spawn("cloud", [*sc, "--fleet", str(keys), "--connect", ep, "--shards",
                                     str(shards), "--shard", str(i), *tr], tmp_path,
                           name=f"shard{i}"))
    for n in nodes[1:]:
        wait_for_log(n, "waiting for sensors")
    uav = spawn("uav", [*sc, "--fleet", str(keys), "--connect", ep, "--trajectory",
                        str(tmp_path / "traj")], tmp_path, name="uavs")
    nodes.append(uav)
    wait_for_log(uav, "t =   5.0 s")
    return uav, ep


@pytest.mark.zenoh
@pytest.mark.slow
def test_a_lockstep_fleet_flies_each_uav_exactly_as_its_sim(tmp_path):
    out = tmp_path / "run"
    res = cloudwing("fleet", "--uavs", "3",
                    "--timing", "lockstep", "--duration-s", "10", "--profile",
                    "bernoulli30", "--seed", "4", "--out", str(out),
                    "--compression", "zstd", timeout=600, cwd=ROOT)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    fleet = json.loads((out / "fleet.json").read_text())
    assert [r["seed"] for r in fleet["uavs"]] == [4, 5, 6]
    assert fleet["aggregate"]["flown"] == 3 and fleet["aggregate"]["safe_mode_ticks"] == 0
    for i, u in enumerate(("uav1", "uav2", "uav3")):
        got = dict(np.load(out / u / "uav.npz"))["state"]
        assert float(np.max(np.abs(got - sim_states("bernoulli30", 4 + i, 10.0)))) == 0.0, u
        for node in ("uav", "cloud", "relay"):         # a lone flight's run directory each
            with open(out / u / f"{node}.mcap", "rb") as fh:   # in the chunks asked for
                chunks = make_reader(fh).get_summary().chunk_indexes
            assert chunks and {c.compression for c in chunks} == {"zstd"}, (u, node)
    cloud = json.loads((out / "cloud.summary.json").read_text())["fleet"]
    assert [c["uav_id"] for c in cloud] == ["uav1", "uav2", "uav3"]
    assert all(c["ticks"] == 500 and c["published"] > 0 for c in cloud)
    assert "mutual TLS" in (out / "cloud.log").read_text()
    # each UAV process's last word to the launcher's progress line: the whole flight
    assert [float((out / u / "uav.progress").read_text()) for u in ("uav1", "uav2", "uav3")] \
        == [10.0] * 3
    rep = cloudwing("report", str(out), "--json", timeout=120, cwd=ROOT)
    rows = json.loads(rep.stdout)["fleet"]
    assert [r["uav_id"] for r in rows] == ["uav1", "uav2", "uav3"]
    assert [r["rmse_altitude_m"] for r in rows] == [r["rmse_altitude_m"] for r in fleet["uavs"]]
    again = cloudwing("replay", "--rerun-cloud", str(out), timeout=300, cwd=ROOT)
    assert again.returncode == 0 and "3/3 UAVs' Clouds identical" in again.stdout, again.stdout


@pytest.mark.zenoh
@pytest.mark.slow
def test_an_emulator_process_of_four_uavs_flies_each_exactly_as_its_sim(tmp_path):
    """`uav --fleet`: four front-ends in one process, one session, one clock; each UAV's
    altitude steps moved by its own seed (reference.vary_m), as `sim --seed` moves them."""
    out = tmp_path / "run"
    res = cloudwing("fleet", "--uavs", "4",
                    "--uav-procs", "1", "--timing", "lockstep", "--duration-s", "12",
                    "--profile", "bernoulli30", "--seed", "7", "--out", str(out),
                    "--set", "reference.vary_m=5", "--no-record", timeout=600, cwd=ROOT)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    uavs = json.loads((out / "uavs1.summary.json").read_text())["fleet"]
    assert [u["uav_id"] for u in uavs] == ["uav1", "uav2", "uav3", "uav4"]
    assert float((out / "uavs1.progress").read_text()) == 12.0
    steps = set()
    for i, u in enumerate(uavs):
        assert u["ticks"] == 600 and u["stalls"] == 0, u
        d = dict(np.load(out / "trajectories" / f"{u['uav_id']}.npz"))
        ref = sim_states("bernoulli30", 7 + i, 12.0, reference__vary_m=5.0)
        assert float(np.max(np.abs(d["state"] - ref))) == 0.0
        steps.add(float(d["h_ref_m"][-1]))
    assert len(steps) == 4                         # four different doublets


def test_fleet_keys_share_one_ca_and_the_acl_admits_the_fleet_certificates(tmp_path):
    make_fleet_dir(tmp_path, fleet_ids(3), keep_ca_key=False)
    assert load_fleet(tmp_path) == ["uav1", "uav2", "uav3"]
    ca = (tmp_path / "tls" / "ca.pem").read_bytes()
    assert all((tmp_path / u / "tls" / "ca.pem").read_bytes() == ca for u in load_fleet(tmp_path))
    assert not (tmp_path / "tls" / "ca-key.pem").exists()
    acl = router_acl(["uav1", "uav2"], {"cloud": ["cloud.fleet"]})
    subjects = {s["id"]: s["cert_common_names"] for s in acl["subjects"]}
    assert subjects["cloud.uav2@uav2"] == ["cloud.uav2", "cloud.fleet"]
    assert subjects["uav.uav2@uav2"] == ["uav.uav2"]          # a UAV's rights stay its own
    assert select(load_fleet(tmp_path), "uav3,uav1") == ["uav1", "uav3"]
    with pytest.raises(ConfigError, match="not in the fleet"):
        select(load_fleet(tmp_path), "uav9")
    with pytest.raises(ConfigError, match="names the fleet-wide"):
        make_fleet_dir(tmp_path / "x", ["fleet"])
    with pytest.raises(ConfigError, match="exists already"):
        make_fleet_dir(tmp_path, fleet_ids(2))


@pytest.mark.zenoh
@pytest.mark.slow
def test_sigkill_of_a_shard_hands_its_uavs_to_their_standby_shards_exactly(tmp_path):
    """Three Cloud shards; each UAV's primary and standby by rendezvous hashing.  Shard 2
    is SIGKILLed mid-flight: its UAVs move to their standbys at a tick boundary (epoch 1),
    the others do not move, nobody enters safe mode, and every flight is still its sim."""
    import signal
    import time

    from cloudwing.cloud_node.shards import assignment, shard_names

    keys = tmp_path / "keys"
    ids = fleet_ids(6)
    make_fleet_dir(keys, ids, keep_ca_key=False)
    sc = ["--profile", "bernoulli30", "--seed", "4", "--duration-s", "20", "--timing",
          "lockstep", "--no-record"]
    nodes: list = []
    try:
        uav, _ = _start_shards(tmp_path, keys, sc, 3, nodes)
        nodes[2].proc.send_signal(signal.SIGKILL)
        assert uav.proc.wait(240) == 0, (tmp_path / "uavs.log").read_text()[-2000:]
    finally:
        time.sleep(0.2)
        for n in reversed(nodes):
            n.stop()
    moved = {u for u, standby in assignment(ids, shard_names(3), "shard2").items()
             if not standby}
    assert moved and len(moved) < len(ids)
    from cloudwing.cloud_node.handover import next_epoch, shard_index
    from cloudwing.cloud_node.shards import ranking

    for i, u in enumerate(json.loads((tmp_path / "uavs.summary.json").read_text())["fleet"]):
        assert u["safe_mode_ticks"] == 0 and u["stalls"] == 0, u
        e = u["epochs"]
        # the standby shard's own epoch (its index): no two Clouds share one
        took = str(next_epoch(0, shard_index(ranking(u["uav_id"], shard_names(3))[1]) or 0))
        assert set(e) == ({"0", took} if u["uav_id"] in moved else {"0"}), (u["uav_id"], e)
        if u["uav_id"] in moved:
            assert e["0"]["last_tick"] < e[took]["first_tick"], e
        got = dict(np.load(tmp_path / "traj" / f"{u['uav_id']}.npz"))["state"]
        assert float(np.max(np.abs(got - sim_states("bernoulli30", 4 + i, 20.0)))) == 0.0


def test_rendezvous_gives_every_uav_one_primary_and_one_standby_and_moves_few():
    from cloudwing.cloud_node.shards import assignment, shard_names

    ids = fleet_ids(300)
    for n in (1, 2, 5):
        names = shard_names(n)
        per = {s: assignment(ids, names, s) for s in names}
        for u in ids:
            roles = [per[s][u] for s in names if u in per[s]]
            assert sorted(roles) == ([False] if n == 1 else [False, True]), (u, roles)
        if n == 5:                                  # about a fifth each
            counts = [sum(1 for sb in per[s].values() if not sb) for s in names]
            assert all(30 <= c <= 90 for c in counts), counts
    five, six = shard_names(5), shard_names(6)
    prim5 = {u for u, sb in assignment(ids, five, "shard1").items() if not sb}
    prim6 = {u for u, sb in assignment(ids, six, "shard1").items() if not sb}
    assert prim6 <= prim5          # adding a shard only takes UAVs away, never reshuffles


@pytest.mark.zenoh
@pytest.mark.slow
def test_a_fleet_relay_changes_its_profile_live_for_one_uav_or_all(tmp_path):
    import time

    from cloudwing.deploy.launch.stack import free_port, spawn, wait_port
    from tests.distributed import cloudwing, wait_for_log

    keys = tmp_path / "keys"
    make_fleet_dir(keys, fleet_ids(3), keep_ca_key=False)
    port = free_port()
    ep = f"tls/127.0.0.1:{port}"
    relay = spawn("relay", ["--profile", "lossless", "--fleet", str(keys), "--listen", ep,
                            "--no-record"], tmp_path)
    try:
        wait_port("127.0.0.1", port)
        wait_for_log(relay, "profile 'lossless'")       # its lanes are declared
        lossy = str(ROOT / "netem" / "profiles" / "bernoulli30.toml")
        one = cloudwing("relay", "set", "--fleet", str(keys), "--uavs", "uav2", "--profile",
                        lossy, "--connect", ep)
        assert one.returncode == 0 and one.stdout.startswith("uav2: profile"), one.stdout
        status = cloudwing("relay", "status", "--fleet", str(keys), "--connect", ep)
        assert status.returncode == 0 and status.stdout.count("status:") == 3, status.stdout
        every = cloudwing("relay", "set", "--fleet", str(keys), "--profile", lossy,
                          "--connect", ep)
        assert every.returncode == 0 and every.stdout.count("in force") == 3, every.stdout
        time.sleep(0.2)
    finally:
        relay.stop()
    lanes = {s["uav_id"]: s for s in json.loads((tmp_path / "relay.summary.json")
                                                .read_text())["fleet"]}
    assert [len(lanes[u]["profile_changes"]) for u in ("uav1", "uav2", "uav3")] == [1, 2, 1]


def _join(tmp_path, keys, sc, ep, shard: int, name: str, uav, n: int, nodes: list,
          trunk: bool = True):
    """Shard ``shard`` of ``shard`` started with --join (appended to ``nodes``), once it
    logged ``n`` hand-overs (within 120 s, the UAVs still flying)."""
    import time

    from cloudwing.deploy.launch.stack import spawn

    node = spawn("cloud", [*sc, "--fleet", str(keys), "--connect", ep, "--shards", str(shard),
                           "--shard", str(shard), "--join", *(["--trunk"] if trunk else [])],
                 tmp_path, name=name)
    nodes.append(node)
    end = time.monotonic() + 120
    while node.log.read_text().count("handed over;") < n:
        assert time.monotonic() < end and uav.proc.poll() is None, "no hand-over"
        time.sleep(0.05)
    return node


def _last_tick(node) -> int:
    """The tick of the last ``tick K:`` line in a node's log (its hand-over's)."""
    return int(node.log.read_text().rsplit("tick ", 1)[1].split(":")[0])


def _fly_past(uav, tick: int, lines: int = 2) -> int:
    """Let the emulator fly ``lines`` of its 5 s progress lines past ``tick``, then end
    its flight (SIGINT: trajectories and summary saved as at the flight's end), so a test
    pays for the flight it checks, not for a long one chosen to outlast start-ups.  The
    tick it was stopped at or after."""
    from tests.distributed import wait_for_log

    mark = (tick // 250 + lines) * 250
    wait_for_log(uav, f"t = {mark * 0.02:5.1f} s", timeout_s=240)
    assert uav.stop(timeout_s=30) == 0, uav.log.read_text()[-2000:]
    return mark


def _same_as_sim_so_far(got: np.ndarray, profile: str, seed: int, duration: float,
                        flown: int) -> None:
    """A flight ended early is its sim's first ticks, bit for bit.  (Stopped early, it is
    checked for safe mode, stalls and epochs only so far: 250-500 ticks past the event.)"""
    assert flown <= len(got) <= duration / 0.02, (len(got), flown)
    ref = sim_states(profile, seed, len(got) * 0.02)
    assert ref.shape == got.shape and float(np.max(np.abs(got - ref))) == 0.0


@pytest.mark.zenoh
@pytest.mark.slow
def test_a_shard_joining_in_flight_takes_its_uavs_exactly_and_covers_them(tmp_path):
    """Two shards fly six UAVs; a third joins at t = 5 s (`cloud --join`).  The UAVs it
    ranks first are handed over at a tick boundary: the joiner commands with epoch 1, the
    old primary follows as standby, the old standby leaves.  Then the joiner is SIGKILLed:
    those UAVs go to the standbys the hand-over made (epoch 2).  Nobody enters safe mode,
    no tick is commanded by two epochs, and every flight is still its sim, bit for bit."""
    import signal
    import time

    from cloudwing.cloud_node.shards import assignment, shard_names
    from tests.distributed import wait_for_log

    keys = tmp_path / "keys"
    ids = fleet_ids(6)
    make_fleet_dir(keys, ids, keep_ca_key=False)
    sc = ["--profile", "bernoulli30", "--seed", "4", "--duration-s", "60", "--timing",
          "lockstep", "--no-record"]
    took = {u for u, standby in assignment(ids, shard_names(3), "shard3").items()
            if not standby}
    assert took and len(took) < len(ids)
    nodes: list = []
    try:
        uav, ep = _start_shards(tmp_path, keys, sc, 2, nodes)
        joiner = _join(tmp_path, keys, sc, ep, 3, "shard3", uav, len(took), nodes)
        at = _last_tick(joiner)
        kill = min(at // 250 + 2, 10) * 250          # flown on a while (the flight: 3000)
        assert kill > at, f"the hand-over came late in the flight (tick {at})"
        wait_for_log(uav, f"t = {kill * 0.02:5.1f} s")
        joiner.proc.send_signal(signal.SIGKILL)
        flown = _fly_past(uav, kill)
    finally:
        time.sleep(0.2)
        for n in reversed(nodes):
            n.stop()
    joined = assignment(ids, shard_names(3), "shard3")
    log = (tmp_path / "shard3.log").read_text()
    assert log.count("handed over; commanding with epoch 3") == len(took), log   # shard3's
    for i, u in enumerate(json.loads((tmp_path / "uavs.summary.json").read_text())["fleet"]):
        assert u["safe_mode_ticks"] == 0 and u["stalls"] == 0, u
        e = u["epochs"]
        if u["uav_id"] not in took:
            assert set(e) == {"0"}, (u["uav_id"], e)
            continue
        # the first primary's, the joiner's (shard3: 3), then its standby's (above 3)
        spans = sorted(e.items(), key=lambda kv: int(kv[0]))
        assert [int(k) for k, _ in spans][:2] == [0, 3] and len(spans) == 3, e
        assert all(a["last_tick"] < b["first_tick"] for (_, a), (_, b) in zip(
            spans, spans[1:], strict=False)), e            # never two at once
        assert spans[2][1]["first_tick"] >= kill, e     # no takeover before the SIGKILL
        got = dict(np.load(tmp_path / "traj" / f"{u['uav_id']}.npz"))["state"]
        _same_as_sim_so_far(got, "bernoulli30", 4 + i, 60.0, flown)
    left = sum(s["left_at_tick"] is not None for n in (1, 2) for s in json.loads(
        (tmp_path / f"shard{n}.summary.json").read_text())["fleet"])
    assert left == len(joined)          # each UAV it serves lost its old standby (or rank 3)


@pytest.mark.zenoh
@pytest.mark.slow
def test_a_killed_shard_restarted_with_join_takes_its_share_back(tmp_path):
    """Two shards fly four UAVs; shard 2 is SIGKILLed (its UAVs go to shard 1, epoch 1,
    and are left without a standby), then restarted with --join: it gets back the UAVs
    it ranks first (epoch 2, shard 1 follows) and follows the others as their standby.
    Every flight stays its sim, bit for bit, with no safe-mode tick.  (Without trunks:
    each UAV's packets on its own keys, as the shard tests above do not.)"""
    import signal
    import time

    from cloudwing.cloud_node.shards import assignment, shard_names

    keys = tmp_path / "keys"
    ids = fleet_ids(4)
    make_fleet_dir(keys, ids, keep_ca_key=False)
    mine = {u for u, sb in assignment(ids, shard_names(2), "shard2").items() if not sb}
    assert mine and len(mine) < len(ids)
    sc = ["--profile", "bernoulli30", "--seed", "9", "--duration-s", "90", "--timing",
          "lockstep", "--no-record"]
    nodes: list = []
    try:
        uav, ep = _start_shards(tmp_path, keys, sc, 2, nodes, trunk=False)
        nodes[2].proc.send_signal(signal.SIGKILL)
        nodes[2].proc.wait(30)
        back = _join(tmp_path, keys, sc, ep, 2, "shard2-again", uav, len(ids), nodes,
                     trunk=False)
        at = _last_tick(back)
        flown = _fly_past(uav, at)
    finally:
        time.sleep(0.2)
        for n in reversed(nodes):
            n.stop()
    log = back.log.read_text()   # type: ignore[union-attr]
    assert log.count("commanding with epoch 2") == len(mine), log
    assert log.count("following as the standby") == len(ids) - len(mine), log
    for i, u in enumerate(json.loads((tmp_path / "uavs.summary.json").read_text())["fleet"]):
        assert u["safe_mode_ticks"] == 0 and u["stalls"] == 0, u
        assert set(u["epochs"]) == ({"0", "1", "2"} if u["uav_id"] in mine else {"0"}), u
        got = dict(np.load(tmp_path / "traj" / f"{u['uav_id']}.npz"))["state"]
        _same_as_sim_so_far(got, "bernoulli30", 9 + i, 90.0, flown)


def test_pin_cores_splits_the_cores_and_spawn_sets_them_before_the_node_runs(tmp_path,
                                                                             monkeypatch):
    import os

    from cloudwing.deploy.launch import fleet
    from cloudwing.deploy.launch.stack import free_port, spawn
    from tests.distributed import wait_for_log

    assert fleet.pinned(False) == {"cloud": None, "edge": None}
    monkeypatch.setattr(os, "sched_getaffinity", lambda _pid: {0, 1, 2, 3, 5})
    assert fleet.pinned(True) == {"cloud": {2, 3, 5}, "edge": {0, 1}}
    monkeypatch.setattr(os, "sched_getaffinity", lambda _pid: {3})
    assert fleet.pinned(True) == {"cloud": None, "edge": None}     # one core: nothing to split
    monkeypatch.undo()
    core = min(os.sched_getaffinity(0))
    relay = spawn("relay", ["--insecure", "--listen", f"tcp/127.0.0.1:{free_port()}",
                            "--no-record"], tmp_path, cpus={core})
    try:
        wait_for_log(relay, "profile")             # running: Zenoh's threads started
        threads = os.listdir(f"/proc/{relay.proc.pid}/task")
        assert len(threads) > 1
        assert all(os.sched_getaffinity(int(t)) == {core} for t in threads)
    finally:
        relay.stop()
