"""What a new user tripped over (a helper's walk through the commands, 2026-12-24), each
fixed and kept fixed: a verdict that named the wrong cause, figures counted past the
flight, errors said after the flight or not at all, messages that named the wrong
thing."""

from __future__ import annotations

import sys
import types

import pytest

from cloudwing.cloud_node.node import CloudFlight
from cloudwing.common.errors import ConfigError
from cloudwing.deploy.launch import stack
from cloudwing.uav_node.node import UavNode
from tests.distributed import cloudwing


def test_an_interrupted_flight_is_said_to_be_interrupted_not_out_of_its_envelope():
    n = UavNode.__new__(UavNode)
    n.counts, n.stop = {}, types.SimpleNamespace(set=True)
    assert n.why_short() == "interrupted: the node was asked to stop"
    n.counts["left_envelope_at_tick"] = 12          # it left the envelope, then was stopped
    assert n.why_short() == "left the flight envelope"
    n.counts, n.stop = {}, types.SimpleNamespace(set=False)
    assert n.why_short() == "left the flight envelope"


def _cloud(**kw: object) -> object:
    base = {"lockstep": False, "alive": {"uav": False}, "mu_log": [1] * 200, "k": 200,
            "phase": "start", "heard": 185, "sc": types.SimpleNamespace(ticks=1500)}
    return types.SimpleNamespace(**{**base, **kw})


def test_a_real_time_cloud_leaves_out_the_ticks_after_its_uav_left():
    # ticks 0..199 flown, the UAV last heard at 185 and gone: 186..199 are not the flight's
    assert CloudFlight.after_the_uav(_cloud()) == 14
    assert CloudFlight.after_the_uav(_cloud(phase="ack")) == 15     # tick 200 half flown
    assert CloudFlight.after_the_uav(_cloud(alive={"uav": True})) == 0   # still there
    assert CloudFlight.after_the_uav(_cloud(lockstep=True)) == 0    # ticks are the UAV's
    assert CloudFlight.after_the_uav(_cloud(heard=-1, mu_log=[0] * 5, k=5)) == 5
    assert CloudFlight.after_the_uav(_cloud(heard=300)) == 0
    # flown to the scenario's end: every tick was the flight's, its last packets lost or not
    assert CloudFlight.after_the_uav(_cloud(k=200, sc=types.SimpleNamespace(ticks=200))) == 0


def test_a_file_error_names_the_file_once_and_a_setting_error_its_key():
    assert str(ConfigError("K/flight/tls", "", "exists already; pass --force")) == \
        "K/flight/tls exists already; pass --force"
    assert str(ConfigError("command line", "--seed", "must be >= 0")) == \
        "command line: '--seed' must be >= 0"


@pytest.mark.parametrize("argv0,on_path,want", [
    (".venv/bin/cloudwing", None, ".venv/bin/cloudwing"),   # after `make demo`: not on PATH
    ("/usr/local/bin/cloudwing", "/usr/local/bin/cloudwing", "cloudwing"),
    ("cloudwing", "/usr/bin/cloudwing", "cloudwing"),
    ("/x/cloudwing/deploy/cli/main.py", None, "cloudwing"),  # python -m
])
def test_the_next_commands_are_suggested_as_the_user_can_type_them(monkeypatch, argv0,
                                                                   on_path, want):
    import shutil

    monkeypatch.setattr(sys, "argv", [argv0])
    monkeypatch.setattr(shutil, "which", lambda _: on_path)
    assert stack.invoked_as() == want


def test_an_output_that_cannot_be_written_is_refused_before_the_flight(tmp_path):
    for flag, path in (("--trajectory", "/proc/x.npz"), ("--mcap", "/proc/x.mcap"),
                       ("--trajectory", str(tmp_path))):
        r = cloudwing("sim", "--duration-s", "60", flag, path)
        assert r.returncode == 2 and "cannot write" in r.stderr, (flag, r.stderr)
        assert "Traceback" not in r.stderr and "altitude RMSE" not in r.stdout, r.stderr
    deep = tmp_path / "new" / "dir" / "x.npz"              # a missing folder is made
    assert cloudwing("sim", "--duration-s", "1", "--trajectory", str(deep)).returncode == 0
    assert deep.is_file()


def test_a_profile_and_a_loss_rate_exclude_each_other():
    r = cloudwing("sim", "--profile", "lossless", "--loss-rate", "0.5", "--duration-s", "1")
    assert r.returncode == 2 and "--profile' and --loss-rate exclude each other" in r.stderr


def test_the_demo_will_not_mix_its_run_into_another(tmp_path):
    (tmp_path / "scenario.json").write_text("{}")
    r = cloudwing("demo", "--out", str(tmp_path), "--duration-s", "1")
    assert r.returncode == 2 and f"--out {tmp_path} holds a run already" in r.stderr, r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scenario.json"]   # nothing started


def test_the_sim_says_how_long_the_onboard_hold_flew():
    r = cloudwing("sim", "--loss-rate", "1", "--duration-s", "3")
    assert r.returncode == 0 and "safe mode (onboard hold)" in r.stdout, r.stdout
    assert "safe mode" not in cloudwing("sim", "--loss-rate", "0", "--duration-s", "3").stdout


def test_a_report_takes_the_uavs_scenario_and_says_when_another_node_flew_another(capsys):
    from cloudwing.deploy.runs.flightlog import _uav_first

    s30 = {"json": '{"flight": {"duration_s": 30}}'}
    s60 = {"json": '{"flight": {"duration_s": 60}}'}
    by_file = {"cloud.mcap": {"scenario": s60, "run": {"node": "cloud"}},
               "relay.mcap": {"scenario": s60, "run": {"node": "relay"}},
               "uav.mcap": {"scenario": s30, "run": {"node": "uav"}}}
    meta = {"scenario": s60, "run": {"node": "cloud"}, "profile": {"json": "{}"}}
    _uav_first(meta, by_file)
    assert meta["scenario"] is s30 and meta["run"] == {"node": "uav"} and "profile" in meta
    err = capsys.readouterr().err
    assert "cloud.mcap, relay.mcap flew another scenario than uav.mcap" in err
    same = {n: {**m, "scenario": s30} for n, m in by_file.items()}
    _uav_first(meta, same)
    assert capsys.readouterr().err == ""               # one scenario: nothing said


def test_the_fleet_line_leaves_out_processes_that_have_ended(tmp_path, monkeypatch):
    """One UAV process that stopped at 3 s must not pin the line at 3 s, and one that died
    before its first tick must not hide the figure for the rest."""
    import subprocess

    from cloudwing.deploy.launch import fleet

    lines: list[str] = []
    ended = subprocess.Popen(["true"])
    ended.wait()
    dead = subprocess.Popen(["true"])
    dead.wait()
    flying = subprocess.Popen(["sleep", "30"])
    nodes = {n: types.SimpleNamespace(log=tmp_path / f"{n}.log", proc=p)
             for n, p in (("uavs1", ended), ("uavs2", dead), ("uavs3", flying))}
    (tmp_path / "uavs1.progress").write_text("3.0\n")       # it stopped at 3 s
    (tmp_path / "uavs3.progress").write_text("12.5\n")      # uavs2 never wrote one

    def said(*a: object, **_: object) -> None:          # the first line, then it ends
        lines.append(" ".join(map(str, a)))
        flying.terminate()
    monkeypatch.setattr("builtins.print", said)
    fleet._wait(nodes, 30.0, 0.0, "UAV processes", None, 30.0)
    first = lines[0]
    assert "flown 12.5 of 30 s" in first and "2/3 UAV processes done" in first, lines


def test_a_rerun_of_the_cloud_takes_the_clouds_own_scenario(tmp_path, capsys):
    """The report's length and verdict are the UAV's; `replay --rerun-cloud` re-runs the
    Cloud as it was started (here with another controller)."""
    import json

    from mcap.writer import Writer

    from cloudwing.common.scenario import load_scenario, scenario_table
    from cloudwing.deploy.runs.flightlog import load

    for node, sc in (("uav", load_scenario("paper", {"flight": {"duration_s": 30.0}})),
                     ("cloud", load_scenario("paper", {"controller": "lqg-hold"}))):
        with open(tmp_path / f"{node}.mcap", "wb") as fh:
            w = Writer(fh)
            w.start(profile="cloudwing")
            w.add_metadata("scenario", {"json": json.dumps(scenario_table(sc))})
            w.add_metadata("run", {"node": node})
            w.finish()
    log = load(tmp_path)
    assert log.scenario.flight.duration_s == 30.0 and log.scenario.controller == "mpc"
    assert log.cloud_scenario is not None and log.cloud_scenario.controller == "lqg-hold"
    assert log.cloud.controller == "lqg-hold"            # what rerun_cloud and report use
    assert "cloud.mcap flew another scenario than uav.mcap" in capsys.readouterr().err


def test_every_beyond_flight_over_zenoh_gives_its_nodes_flags_they_take(tmp_path):
    """`campaign beyond --over-zenoh`: a burst variant has a profile, which the nodes take
    alone (beside a loss rate they refuse it); each spec's flags build a scenario."""
    from cloudwing.common.scenario import load_scenario
    from cloudwing.deploy.cli.main import build_parser
    from cloudwing.deploy.cli.scenario_args import scenario_from_args
    from cloudwing.deploy.experiments.engine import _table, over_zenoh_argv
    from cloudwing.deploy.experiments.paper import CampaignSettings, specs

    cs = CampaignSettings("beyond", rates=(0.3,))
    todo = specs(cs, load_scenario("paper"), tmp_path)
    assert any(s.profile for s in todo) and any(not s.profile for s in todo)
    for s in todo:
        args = build_parser().parse_args(["uav", *over_zenoh_argv(s, _table(s))])
        sc = scenario_from_args(args)
        assert (sc.network.profile or None) == (s.profile or None), s.key
        if not s.profile:
            assert (sc.network.sensor_loss_rate, sc.network.actuator_loss_rate) == (
                s.sensor_loss, s.actuator_loss), s.key


@pytest.mark.zenoh
def test_a_node_that_never_flew_leaves_no_run_directory_behind(tmp_path):
    """No router at the endpoint: the node says so, and what it made for the run's
    recording goes again (its default runs/<timestamp>/, and its files in a folder the
    user named, which stays with the user's own files)."""
    keys = tmp_path / "K"
    assert cloudwing("keys", "--out", str(keys)).returncode == 0
    dead = ["--wait-for-router-s", "0", "--connect", "tls/127.0.0.1:1"]
    r = cloudwing("uav", "--keys", str(keys), *dead, cwd=tmp_path)
    assert r.returncode == 2 and "nothing is listening there" in r.stderr, r.stderr
    assert not (tmp_path / "runs").exists()
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep")
    r = cloudwing("cloud", "--keys", str(keys), *dead, "--out", str(mine), cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    assert sorted(p.name for p in mine.iterdir()) == ["notes.txt"]


def test_cloud_set_says_a_misspelt_or_moved_key_is_not_a_setting():
    from cloudwing.common.scenario import load_scenario

    f = types.SimpleNamespace(sc=load_scenario("paper"))
    assert CloudFlight.not_in_flight(f, {"mpc.Nc": 5, "mpc.qy_theta": 0.2}) == ""
    assert CloudFlight.not_in_flight(f, {"mpc.qy_thta": 0.2}).startswith(
        "--set mpc.qy_thta is not a known setting")
    assert CloudFlight.not_in_flight(f, {"mpc.u_limit_deg": 20}).startswith(
        "--set mpc.u_limit_deg is no longer a setting")
    assert CloudFlight.not_in_flight(f, {"flight.Ts_s": 0.01}).startswith(
        "flight.Ts_s cannot change in flight")


def test_a_rate_beside_a_scenario_files_profile_is_refused_not_ignored(tmp_path):
    f = tmp_path / "bursty.toml"
    f.write_text('extends = "paper"\n[network]\nprofile = "ge_bursty"\n')
    r = cloudwing("sim", "--scenario", str(f), "--loss-rate", "0.2", "--duration-s", "1")
    assert r.returncode == 2 and "'--loss-rate' would be ignored" in r.stderr, r.stderr
    r = cloudwing("sim", "--scenario", str(f), "--loss-rate", "0.2", "--duration-s", "1",
                  "--set", "network.profile=''")             # on rates, as asked
    assert r.returncode == 0, r.stderr


def test_the_demos_default_loss_gives_way_to_a_scenarios_own_profile(tmp_path):
    """The demo flies Bernoulli 30 % unless told otherwise; a scenario with its own
    profile is telling it otherwise (its default rate must not be refused beside it).
    Stopped at the used --out, which comes after the scenario's checks: nothing flies."""
    f = tmp_path / "bursty.toml"
    f.write_text('extends = "paper"\n[network]\nprofile = "ge_bursty"\n')
    used = tmp_path / "used"
    used.mkdir()
    (used / "scenario.json").write_text("{}")
    r = cloudwing("demo", "--scenario", str(f), "--out", str(used), "--duration-s", "1")
    assert r.returncode == 2 and "holds a run already" in r.stderr, r.stderr
