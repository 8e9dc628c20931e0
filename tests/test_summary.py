"""The demo's flight summary says when the Cloud never commanded the flight (a fresh
machine's first demo once flew on safe mode throughout and read "stable True")."""

from __future__ import annotations

from cloudwing.deploy.launch.stack import print_flight_summary


def _uav(**over):
    return {"rmse_altitude_m": 0.0, "stable": True, "actuator_drop_rate": 0.0,
            "max_consecutive_drops_actuator": 0, "timing": "realtime", "ticks": 250,
            "deadline_misses": 0, "overruns": 0, "safe_mode_ticks": 0,
            "received_control": {"used": 250, "total": 250}, **over}


def test_a_flight_the_cloud_never_commanded_says_so(capsys):
    print_flight_summary(_uav(received_control={}, safe_mode_ticks=240), None, None)
    out = capsys.readouterr().out
    assert "safe mode (onboard hold)      240 of 250 ticks" in out
    assert "the Cloud never commanded this flight" in out


def test_a_commanded_flight_has_no_such_note(capsys):
    print_flight_summary(_uav(), None, None)
    out = capsys.readouterr().out
    assert "never commanded" not in out and "safe mode (onboard" not in out


def test_the_demo_says_when_the_reference_never_moved(capsys):
    print_flight_summary(_uav(reference_steps=0), None, None)
    assert "did not change in this flight: nothing to track" in capsys.readouterr().out
    print_flight_summary(_uav(reference_steps=2), None, None)
    assert "nothing to track" not in capsys.readouterr().out


def test_the_fleet_says_when_no_reference_moved(capsys):
    from cloudwing.deploy.launch.fleet import print_fleet

    rows = [{"uav_id": f"uav{i}", "seed": i, "stable": True, "rmse_altitude_m": 0.0,
             "reference_steps": steps} for i, steps in enumerate((0, 0))]
    print_fleet(rows)
    assert "nothing to track" in capsys.readouterr().out
    rows[1]["reference_steps"] = 1
    print_fleet(rows)
    assert "nothing to track" not in capsys.readouterr().out


def test_sim_says_when_the_reference_never_moved(capsys):
    from cloudwing.deploy.cli.main import build_parser
    from cloudwing.deploy.cli.sim import run

    assert run(build_parser().parse_args(["sim", "--duration-s", "5", "--loss-rate", "0"])) == 0
    assert "nothing to track" in capsys.readouterr().out
