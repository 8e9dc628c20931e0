"""What a UAV says while it waits for its relay and Cloud, and the flag that bounds it
(a newcomer's UAV started before its peers on another host waited 30 s in silence)."""

from __future__ import annotations

import types

import pytest

from cloudwing.deploy.cli.main import build_parser
from cloudwing.uav_node.fleet import _missing
from cloudwing.uav_node.node import UavNode, UavNodeSettings, waited


@pytest.mark.parametrize("value,want", [("inf", float("inf")), ("0", 0.0), ("12.5", 12.5)])
def test_the_flag_takes_seconds_or_inf(value, want):
    assert build_parser().parse_args(["uav", "--wait-for-peers-s", value]).wait_for_peers_s \
        == want


@pytest.mark.parametrize("value", ["-1", "nan", "soon"])
def test_the_flag_refuses_what_is_not_a_wait(value, capsys):
    with pytest.raises(SystemExit) as exc:
        build_parser().parse_args(["uav", "--wait-for-peers-s", value])
    assert exc.value.code == 2
    assert "--wait-for-peers-s: must be" in capsys.readouterr().err


def _node(relay: bool, cloud: bool, uav_id: str = "uav1") -> UavNode:
    n = UavNode.__new__(UavNode)             # only the peers' tokens and the id are read
    n.alive = {"relay": relay, "cloud": cloud}
    n.s = UavNodeSettings(uav_id=uav_id)
    return n


@pytest.mark.parametrize("relay,cloud,want", [(True, False, "Cloud"), (False, True, "relay"),
                                              (False, False, "relay and the Cloud")])
def test_the_uav_names_the_peer_it_still_lacks(relay, cloud, want):
    assert UavNode.missing(_node(relay, cloud)) == want


def test_the_fleet_names_what_each_group_of_uavs_lacks():
    down = [_node(True, False, "uav2"), _node(True, False, "uav3"), _node(False, False, "uav7")]
    assert _missing(down) == ("the Cloud of 2 UAVs (uav2 ...); the relay and the Cloud of "
                              "1 UAV (uav7)")


def test_the_waiting_line_says_the_limit_or_that_there_is_none():
    assert waited(5.2, UavNodeSettings(wait_for_peers_s=30.0)) == \
        "5 s of 30 s, --wait-for-peers-s"
    assert waited(5.2, UavNodeSettings(wait_for_peers_s=float("inf"))) == \
        "5 s, no limit, --wait-for-peers-s"


def test_a_fleet_run_reads_each_uavs_reference_steps_into_its_row(capsys):
    """The fleet summary's note comes from its own rows (made from each UAV's summary)."""
    from cloudwing.deploy.launch.fleet import _rows, print_fleet

    def node(name, result):
        return types.SimpleNamespace(name=name, result=lambda: result)
    flown = {"fleet": [{"uav_id": f"uav{i}", "rmse_altitude_m": 0.0, "stable": True,
                        "reference_steps": 0, "timing": "lockstep"} for i in (1, 2)]}
    uavs = {"uavs1": node("uavs1", flown)}
    rows = _rows(["uav1", "uav2"], uavs, [node("relay", {}), node("cloud", {})], 0)
    assert [r["reference_steps"] for r in rows] == [0, 0]
    print_fleet(rows)
    assert "nothing to track" in capsys.readouterr().out
