"""Issue #10: `cloudwing cloud set` changes a flying Cloud (real processes, mutual TLS, the
operator's signed request): the control sequences change from the switch tick on and not
before, with no elevator step beyond the servo's rate limit."""

from __future__ import annotations

import json
import re
import time
from pathlib import Path

import numpy as np
import pytest

from cloudwing.cloud_node.design import design
from cloudwing.common.airframe import load_named_airframe
from cloudwing.common.recorder import iter_file
from cloudwing.common.scenario import load_scenario
from cloudwing.deploy.launch.stack import free_port, start_stack
from tests.distributed import cloudwing, explain, wait_for_log

pytestmark = [pytest.mark.zenoh, pytest.mark.slow]
SWITCH = 600


def sequences(mcap: Path) -> dict[int, list]:
    out = {}
    for topic, _, _, data, _ in iter_file(mcap):
        if topic == "/cloud/mpc":
            m = json.loads(data)
            out[m["tick"]] = m["sequence"]
    return out


def test_changing_nc_in_flight_changes_control_from_the_switch_tick_on(tmp_path):
    port = free_port()
    argv = ["--profile", "bernoulli30", "--seed", "4", "--duration-s", "30"]
    traj = tmp_path / "uav.npz"
    st = start_stack(argv, "lockstep", port, tmp_path, uav_extra=["--trajectory", str(traj)])
    try:
        wait_for_log(st.uav, "t =   5.0 s")
        at = SWITCH
        for _ in range(3):
            r = cloudwing("cloud", "set", "--set", "mpc.Nc=5", "--at-tick", str(at),
                          "--keys", str(tmp_path / "keys"), "--connect", f"tls/127.0.0.1:{port}")
            # a tick the flight (lockstep: as fast as the machine goes) passed while the
            # command started is refused, never moved: ask for a later one
            passed = re.search(r"the next boundary is tick (\d+)", r.stdout)
            if passed is None:
                break
            at = int(passed[1]) + 300
        m = re.search(r"in force from tick (\d+)", r.stdout)
        assert r.returncode == 0 and m, r.stdout + r.stderr
        switch = int(m[1])
        assert switch == at and SWITCH <= switch < 1400, (switch, at)
        rc = st.the_uav().proc.wait(240)
    finally:
        time.sleep(0.2)
        st.stop()
    assert rc == 0, explain({f"{n}_log": (tmp_path / f"{n}.log").read_text()
                             for n in ("uav", "cloud", "relay")})
    ref_mcap = tmp_path / "ref.mcap"
    assert cloudwing("sim", *argv, "--mcap", str(ref_mcap), "--json").returncode == 0
    got, ref = sequences(tmp_path / "cloud.mcap"), sequences(ref_mcap)
    assert all(got[k] == ref[k] for k in range(switch)), "changed before the switch"
    assert got[switch] != ref[switch], "not changed at the switch tick"
    assert (st.cloud.result() or {})["reconfigurations"] == [
        {"tick": switch, "set": {"mpc.Nc": 5}}]
    sc = load_scenario("paper")
    d = design(load_named_airframe(sc.flight.airframe), sc)
    elev = dict(np.load(traj))["elevator_cmd_rad"]
    assert float(np.max(np.abs(np.diff(elev)))) <= d.du_max_rad * (1 + 1e-9)
    rep = cloudwing("report", str(tmp_path), "--no-plots")
    assert f"reconfigured from tick {switch}: mpc.Nc=5" in rep.stdout, rep.stdout


def test_a_key_that_cannot_change_in_flight_is_refused(tmp_path):
    port = free_port()
    # long enough for every request below on a slow machine; stopped once they are made
    st = start_stack(["--profile", "lossless", "--duration-s", "40"], "realtime", port,
                     tmp_path)
    try:
        wait_for_log(st.uav, "t =   5.0 s")
        r = cloudwing("cloud", "set", "--set", "mpc.Np=20", "--keys", str(tmp_path / "keys"),
                      "--connect", f"tls/127.0.0.1:{port}")
        assert r.returncode == 2 and "cannot change in flight" in r.stdout, r.stdout + r.stderr
        # a misspelt key is said to be one, not to be fixed in flight
        r = cloudwing("cloud", "set", "--set", "mpc.qy_thta=0.2", "--keys",
                      str(tmp_path / "keys"), "--connect", f"tls/127.0.0.1:{port}")
        assert r.returncode == 2 and "--set mpc.qy_thta is not a known setting" in r.stdout, \
            r.stdout + r.stderr
        # a tick already flown is refused, not silently moved (a standby would switch
        # out of step with its primary)
        r = cloudwing("cloud", "set", "--set", "mpc.Nc=5", "--at-tick", "1", "--keys",
                      str(tmp_path / "keys"), "--connect", f"tls/127.0.0.1:{port}")
        assert r.returncode == 2 and "tick 1 has passed" in r.stdout, r.stdout + r.stderr
        r = cloudwing("cloud", "set", "--set", "mpc.Nc=500", "--keys", str(tmp_path / "keys"),
                      "--connect", f"tls/127.0.0.1:{port}")
        assert r.returncode == 2 and "Nc" in r.stdout, r.stdout + r.stderr
        other = tmp_path / "other"
        assert cloudwing("keys", "--out", str(other)).returncode == 0
        r = cloudwing("cloud", "set", "--set", "mpc.Nc=5", "--keys", str(other), "--connect",
                      f"tls/127.0.0.1:{port}")
        assert r.returncode != 0                     # another flight's CA: not even a link
    finally:
        st.stop()
    assert (st.cloud.result() or {})["reconfigurations"] == []
