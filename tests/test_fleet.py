"""Issue #10, first part: one Cloud process and one relay serve a fleet (real processes,
mutual TLS, the fleet's access control); in lockstep each UAV flies exactly its sim."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from common.acl import router_acl
from common.errors import ConfigError
from deploy.cli.fleet_keys import fleet_ids, load_fleet, make_fleet_dir, select
from tests.test_attacks import sim_states

ROOT = Path(__file__).parents[1]


def test_a_lockstep_fleet_flies_each_uav_exactly_as_its_sim(tmp_path):
    out = tmp_path / "run"
    res = subprocess.run([sys.executable, "-m", "deploy.cli.main", "fleet", "--uavs", "3",
                          "--timing", "lockstep", "--duration-s", "20", "--profile",
                          "bernoulli30", "--seed", "4", "--out", str(out)],
                         capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    fleet = json.loads((out / "fleet.json").read_text())
    assert [r["seed"] for r in fleet["uavs"]] == [4, 5, 6]
    assert fleet["aggregate"]["flown"] == 3 and fleet["aggregate"]["safe_mode_ticks"] == 0
    for i, u in enumerate(("uav1", "uav2", "uav3")):
        got = dict(np.load(out / u / "uav.npz"))["state"]
        assert float(np.max(np.abs(got - sim_states("bernoulli30", 4 + i, 20.0)))) == 0.0, u
        for node in ("uav", "cloud", "relay"):         # a lone flight's run directory each
            assert (out / u / f"{node}.mcap").stat().st_size > 0, (u, node)
    cloud = json.loads((out / "cloud.summary.json").read_text())["fleet"]
    assert [c["uav_id"] for c in cloud] == ["uav1", "uav2", "uav3"]
    assert all(c["ticks"] == 1000 and c["published"] > 0 for c in cloud)
    assert "mutual TLS" in (out / "cloud.log").read_text()


def test_an_emulator_process_of_four_uavs_flies_each_exactly_as_its_sim(tmp_path):
    """`uav --fleet`: four front-ends in one process, one session, one clock."""
    out = tmp_path / "run"
    res = subprocess.run([sys.executable, "-m", "deploy.cli.main", "fleet", "--uavs", "4",
                          "--uav-procs", "1", "--timing", "lockstep", "--duration-s", "10",
                          "--profile", "bernoulli30", "--seed", "7", "--out", str(out),
                          "--no-record"], capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    uavs = json.loads((out / "uavs1.summary.json").read_text())["fleet"]
    assert [u["uav_id"] for u in uavs] == ["uav1", "uav2", "uav3", "uav4"]
    for i, u in enumerate(uavs):
        assert u["ticks"] == 500 and u["stalls"] == 0, u
        got = dict(np.load(out / "trajectories" / f"{u['uav_id']}.npz"))["state"]
        assert float(np.max(np.abs(got - sim_states("bernoulli30", 7 + i, 10.0)))) == 0.0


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
