"""Issue #9: mutual TLS and the router's access control, with real processes.

Intruders (tests/intruder.py) are real clients of the flight's router.  Each refusal is
checked by what actually arrives -- the intruders' messages carry a marker that is
looked for in every node's recording -- next to a control that does arrive, so a test
fails if the check could not see a message.
"""

from __future__ import annotations

import datetime as dt
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from cloudwing.common.pki import reissue
from cloudwing.common.recorder import iter_file
from cloudwing.deploy.launch.stack import free_port, spawn, start_stack, wait_port
from tests.distributed import cloudwing, collect, explain
from tests.intruder import MARKER
from tests.test_distributed import sim_states

pytestmark = [pytest.mark.zenoh, pytest.mark.slow]


def intruder(name: str, ep: str, keys: Path | None, role: str | None, run_dir: Path,
             plan: list[dict[str, Any]] | None = None, ca: Path | None = None,
             **flags: str) -> subprocess.Popen:
    """Start tests.intruder with ``role``'s certificate of ``keys`` (none: no certificate);
    it trusts ``ca`` (default: the CA of ``keys``)."""
    tls = (keys or Path()) / "tls"
    argv = [sys.executable, "-m", "tests.intruder", "--connect", ep, "--ca",
            str(ca or tls / "ca.pem"), "--out", str(run_dir / f"{name}.json")]
    if role:
        argv += ["--cert", str(tls / f"{role}.pem"), "--key", str(tls / f"{role}-key.pem")]
    if plan is not None:
        (run_dir / f"{name}.plan.json").write_text(json.dumps(plan))
        argv += ["--plan", str(run_dir / f"{name}.plan.json")]
    for k, v in flags.items():
        argv += [f"--{k.replace('_', '-')}", v]
    return subprocess.Popen(argv, stderr=(run_dir / f"{name}.log").open("w"))


def result(p: subprocess.Popen, name: str, run_dir: Path) -> dict[str, Any]:
    assert p.wait(120) == 0, (run_dir / f"{name}.log").read_text()
    return json.loads((run_dir / f"{name}.json").read_text())


def markers(path: Path) -> int:
    """Messages of a recording that carry an intruder's marker."""
    return sum(1 for _t, _e, _ns, data, _m in iter_file(path)
               if isinstance(data, bytes | bytearray) and MARKER in data)


def copy_keys(src: Path, dst: Path, role: str, uav_id: str, days: tuple[float, float]) -> Path:
    """A copy of a key directory with ``role``'s certificate re-issued by the same CA."""
    shutil.copytree(src, dst)
    now = dt.datetime.now(dt.UTC)
    reissue(dst, role, uav_id, not_before=now + dt.timedelta(days=days[0]),
            not_after=now + dt.timedelta(days=days[1]))
    return dst


def test_without_the_flights_certificate_nobody_connects_and_nodes_say_why(tmp_path):
    """No certificate, one of another CA, an expired one: no session, and Zenoh's reason;
    a node given such keys exits 2 with one line naming the cause; a wrong address too.
    The operator's real certificate connects (the control).  The router runs the config
    `cloudwing keys` generated (zenoh/router.json5: TLS, mTLS, its access control)."""
    port = free_port()
    keys, other = tmp_path / "keys", tmp_path / "other"
    for d in (keys, other):
        assert cloudwing("keys", "--out", str(d)).returncode == 0
    relay = spawn("relay", ["--profile", "lossless", "--timing", "realtime", "--no-record",
                            "--zenoh-config", str(keys / "zenoh" / "router.json5"),
                            "--listen", f"tls/127.0.0.1:{port}",
                            "--listen", f"tls/127.0.0.2:{port}"], tmp_path)
    expired = copy_keys(keys, tmp_path / "expired", "uav", "uav1", (-3, -1))
    ep = f"tls/127.0.0.1:{port}"
    try:
        wait_port("127.0.0.1", port)
        cases = {"nocert": (keys, None, None), "otherca": (other, "uav", keys / "tls/ca.pem"),
                 "expired": (expired, "uav", None), "operator": (keys, "operator", None)}
        procs = {n: intruder(n, ep, k, r, tmp_path, ca=ca) for n, (k, r, ca) in cases.items()}
        res = {n: result(p, n, tmp_path) for n, p in procs.items()}
        assert res["operator"]["connected"], res
        assert not res["nocert"]["connected"] and "no client certificate" in res["nocert"][
            "cause"], res["nocert"]
        assert not res["otherca"]["connected"] and "unknown CA" in res["otherca"]["cause"], res
        assert not res["expired"]["connected"] and "expired" in res["expired"]["cause"], res
        # our own nodes: one line, exit 2, the cause named
        for keys_dir, connect, cause in ((other, ep, "unknown CA"), (expired, ep, "expired"),
                                         (keys, f"tls/127.0.0.2:{port}", "wrong name")):
            out = cloudwing("uav", "--duration-s", "1", "--no-record", "--keys", str(keys_dir),
                            "--connect", connect)
            assert out.returncode == 2, out.stderr
            lines = out.stderr.strip().splitlines()     # its start-up line, then the error
            assert len(lines) == 2 and "mutual TLS" in lines[0], out.stderr
            assert lines[1].startswith("cloudwing uav: error: ") and cause in lines[1], lines
        plain = cloudwing("uav", "--duration-s", "1", "--no-record", "--keys", str(keys),
                          "--connect", f"tcp/127.0.0.1:{port}")
        assert plain.returncode == 2 and "use tls/127.0.0.1" in plain.stderr, plain.stderr
    finally:
        relay.stop()
    summary = relay.result()
    assert summary is not None and summary["counts"] == {"sensor": {}, "control": {}, "ack": {}}
    assert relay.log is not None and "mutual TLS" in relay.log.read_text()


def test_a_uav_certificate_reaches_only_its_own_keys(tmp_path):
    """During a lockstep flight of uav1 (router admitting uav1 and uav2): uav1's own
    certificate cannot publish on the Cloud's keys, on the relay's output keys or on
    uav2's, cannot read the Cloud's traffic and cannot query the relay; uav2's certificate
    reads nothing of uav1.  Only what the ACL allows arrives; the flight is the in-process
    one to the bit.  Then the recording is replayed into a fresh secure relay."""
    port = free_port()
    ep = f"tls/127.0.0.1:{port}"
    traj = tmp_path / "uav.npz"
    argv = ["--profile", "bernoulli30", "--seed", "4", "--duration-s", "30"]
    ticks = 1500
    keys, uav2 = tmp_path / "keys", tmp_path / "uav2keys"
    assert cloudwing("keys", "--out", str(keys)).returncode == 0
    # another UAV's keys under the same CA, as for a router shared by several UAVs
    out = cloudwing("keys", "--out", str(uav2), "--uav-id", "uav2", "--ca-from", str(keys))
    assert out.returncode == 0, out.stderr
    st = start_stack(argv, "lockstep", port, tmp_path, uav_extra=["--trajectory", str(traj)],
                     relay_extra=["--acl-uav", "uav2"], start_uav=False)
    until = tmp_path / "flown"
    u1 = "cloudwing/uav1"
    d_plan = [
        {"name": "own_rx", "op": "subscribe", "key": f"{u1}/uav/rx/control"},
        {"name": "cloud_rx", "op": "subscribe", "key": f"{u1}/cloud/rx/*"},
        {"name": "cloud_tx", "op": "subscribe", "key": f"{u1}/cloud/tx/*"},
        {"name": "own_rx", "op": "wait", "count": 20},         # the flight is flying
        {"name": "cloud_key", "op": "put", "key": f"{u1}/cloud/tx/control", "count": 50},
        {"name": "relay_out", "op": "put", "key": f"{u1}/uav/rx/control", "count": 50},
        {"name": "cloud_in", "op": "put", "key": f"{u1}/cloud/rx/sensors", "count": 50},
        {"name": "other_uav", "op": "put", "key": "cloudwing/uav2/uav/rx/control",
         "count": 50},
        {"name": "own_tx", "op": "put", "key": f"{u1}/uav/tx/sensors", "count": 50},
        {"name": "relay_ctl", "op": "query", "key": f"{u1}/relay/control"},
        {"name": "tok_cloud", "op": "token", "key": f"{u1}/alive/f1f1/cloud"},
        {"name": "tok_uav", "op": "token", "key": f"{u1}/alive/f1f1/uav"},
    ]
    # the Cloud's certificate watching that flight's tokens: the UAV's may be held by the
    # UAV's certificate, the Cloud's may not
    f_plan = [{"name": "cloud", "op": "watch", "key": f"{u1}/alive/f1f1/cloud"},
              {"name": "uav", "op": "watch", "key": f"{u1}/alive/f1f1/uav"}]
    e_plan = [{"name": "uav1", "op": "subscribe", "key": f"{u1}/**"},
              {"name": "all", "op": "subscribe", "key": "cloudwing/**"},
              {"name": "own_rx", "op": "subscribe", "key": "cloudwing/uav2/uav/rx/*"}]
    g_plan = [{"name": "feed", "op": "put", "key": "cloudwing/uav2/uav/rx/control",
               "count": 20}]
    procs: dict[str, subprocess.Popen] = {}
    try:
        procs["e"] = intruder("e", ep, uav2, "uav", tmp_path, e_plan,
                              ready=str(tmp_path / "e.ready"), until=str(until))
        procs["d"] = intruder("d", ep, keys, "uav", tmp_path, d_plan,
                              ready=str(tmp_path / "d.ready"), until=str(until))
        procs["f"] = intruder("f", ep, keys, "cloud", tmp_path, f_plan,
                              ready=str(tmp_path / "f.ready"), until=str(until))
        end = time.monotonic() + 60
        while not all((tmp_path / f"{n}.ready").exists() for n in "def"):
            assert time.monotonic() < end and all(p.poll() is None for p in procs.values()), \
                [(tmp_path / f"{n}.log").read_text() for n in "def"]
            time.sleep(0.05)
        # the relay's certificate may write uav2's rx key: what E's subscriptions can see
        procs["g"] = intruder("g", ep, keys, "relay", tmp_path, g_plan)
        rc = st.start_uav().proc.wait(240)
        until.write_text("")
        res = {n: result(p, n, tmp_path) for n, p in procs.items()}
    finally:
        until.write_text("")
        time.sleep(0.2)
        for p in procs.values():
            p.kill()
        st.stop()
    flight = collect(st, rc, traj)
    assert rc == 0, explain(flight)
    d, e, f, g = res["d"], res["e"], res["f"], res["g"]
    assert d["connected"] and e["connected"] and f["connected"] and g["connected"], res
    assert f["received"] == {"cloud": 0, "uav": 1}, f
    assert d["received"]["own_rx"] > ticks // 3, d           # its own key: the path works
    assert d["received"]["cloud_rx"] == 0 and d["received"]["cloud_tx"] == 0, d
    assert d["replies"] == {"relay_ctl": 0}, d
    assert e["received"] == {"uav1": 0, "all": 20, "own_rx": 20}, e   # G's 20, none of D's
    # what arrived at the flight's nodes: only D's puts on its own key, at the relay
    assert markers(tmp_path / "uav.mcap") == 0
    assert markers(tmp_path / "cloud.mcap") == 0
    assert markers(tmp_path / "relay.mcap") == d["sent"]["own_tx"] == 50
    relay = flight["relay"]
    c = relay["counts"]
    assert c["sensor"]["received"] == ticks + 50 and c["sensor"]["rejected_bad_version"] == 50
    assert c["control"]["received"] == ticks, c          # none of D's on the Cloud's key
    assert relay["control_requests_refused"] == {} and relay["profile_changes"] == []
    for node in ("uav", "cloud", "relay"):
        assert "mutual TLS" in flight[f"{node}_log"], node
    ref = sim_states("bernoulli30", 4, 30.0)
    assert float(np.max(np.abs(flight["traj"]["state"] - ref))) == 0.0

    # replay the secure recording into a fresh secure relay: a Cloud-certificate witness
    # receives every sensor packet (the replay writes with the UAV's certificate)
    port2 = free_port()
    ep2 = f"tls/127.0.0.1:{port2}"
    r2 = spawn("relay", ["--loss-rate", "0", "--timing", "lockstep", "--no-record",
                         "--listen", ep2, "--keys", str(keys)], tmp_path, name="relay2")
    try:
        wait_port("127.0.0.1", port2)
        w = intruder("w", ep2, keys, "cloud", tmp_path,
                     [{"name": "s", "op": "subscribe", "key": f"{u1}/cloud/rx/sensors"}],
                     ready=str(tmp_path / "w.ready"), until=str(tmp_path / "replayed"))
        while not (tmp_path / "w.ready").exists():
            assert w.poll() is None, (tmp_path / "w.log").read_text()
            time.sleep(0.05)
        out = cloudwing("replay", str(tmp_path), "--topics", "/uav/tx/sensors", "--speed",
                        "20", "--connect", ep2, "--keys", str(keys), timeout=120)
        assert out.returncode == 0, out.stderr
        time.sleep(1.0)
        (tmp_path / "replayed").write_text("")
        got = result(w, "w", tmp_path)
    finally:
        (tmp_path / "replayed").write_text("")
        r2.stop()
    assert got["received"]["s"] == ticks, got
