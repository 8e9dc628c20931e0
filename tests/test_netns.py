"""Issue #4: three hosts (network namespaces made by the test), Cloud -> UAV only via relay."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from cloudwing.deploy.launch.netns import CLOUD_IP, PORT, UAV_IP, Topology, fly_across, reachable
from tests.distributed import can_make_netns
from tests.test_distributed import sim_states

pytestmark = [pytest.mark.netns, pytest.mark.zenoh, pytest.mark.slow]


@pytest.fixture(scope="module", autouse=True)
def _netns_available() -> None:
    """Probe (``ip netns add``) only when a test of this module is about to run, never at
    collection; skip with the probe's reason when namespaces cannot be made here."""
    why = can_make_netns()
    if why:
        pytest.skip(why)


def test_lockstep_across_three_namespaces_is_identical_to_sim(tmp_path):
    """Mutual TLS and the router's access control on (the default), the router's
    certificate naming its two addresses."""
    with Topology(f"t{os.getpid() % 100000}") as topo:
        assert not reachable(topo.cloud, UAV_IP, PORT), "the Cloud must not reach the UAV"
        assert not reachable(topo.uav, CLOUD_IP, PORT), "the UAV must not reach the Cloud"
        traj = tmp_path / "uav.npz"
        argv = ["--scenario", "paper", "--profile", "ge_bursty", "--seed", "4",
                "--duration-s", "20"]
        rc = fly_across(topo, argv, "lockstep", tmp_path, uav_extra=["--trajectory", str(traj)])
        logs = "\n".join((tmp_path / f"{n}.log").read_text()[-2000:]
                         for n in ("uav", "cloud", "relay") if (tmp_path / f"{n}.log").exists())
        assert rc == 0, logs
        for n in ("uav", "cloud", "relay"):
            assert "mutual TLS" in (tmp_path / f"{n}.log").read_text(), n
        relay = json.loads((tmp_path / "relay.summary.json").read_text())
        sensor = relay["counts"]["sensor"]
        assert sensor["delivered"] + sensor["dropped"] == 1000    # every packet via the relay
    got = np.load(traj)["state"]
    ref = sim_states("ge_bursty", 4, 20.0)
    assert got.shape == ref.shape
    assert float(np.max(np.abs(got - ref))) == 0.0
    leftover = os.popen("ip netns list").read()
    assert topo.uav not in leftover and topo.cloud not in leftover
