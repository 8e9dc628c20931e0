"""Issue #3: bad scenario input is refused with the key named."""

from __future__ import annotations

import pytest

from cloudwing.common.errors import ConfigError
from cloudwing.common.scenario import load_scenario
from tests.distributed import cloudwing


def write(tmp_path, text):
    p = tmp_path / "s.toml"
    p.write_text(text)
    return str(p)


def test_paper_scenario_loads_with_the_paper_values():
    s = load_scenario("paper")
    assert (s.mpc.Np, s.mpc.Nc, s.mpc.qy_theta, s.mpc.r_du_elevator) == (10, 1, 0.08, 0.1)
    assert s.kfln.process_noise_lon == (5e-7, 5e-7, 5e-7, 1e-2)
    assert (s.outer.altitude.kp, s.outer.altitude.ki) == (0.3, 0.001)
    assert s.ticks == 3000


def test_unknown_key_is_named(tmp_path):
    with pytest.raises(ConfigError, match=r"'mpc\.Npp' is not a known setting"):
        load_scenario(write(tmp_path, "[mpc]\nNpp = 3\n"))


def test_unknown_section_is_named(tmp_path):
    with pytest.raises(ConfigError, match=r"'controler' is not a known setting"):
        load_scenario(write(tmp_path, 'controler = "mpc"\n'))


def test_out_of_range_value_is_named(tmp_path):
    with pytest.raises(ConfigError, match=r"'network\.sensor_loss_rate' must be <= 1"):
        load_scenario(write(tmp_path, "[network]\nsensor_loss_rate = 1.5\n"))


def test_wrong_type_is_named(tmp_path):
    with pytest.raises(ConfigError, match=r"'mpc\.Np' must be an integer"):
        load_scenario(write(tmp_path, "[mpc]\nNp = 2.5\n"))


def test_nc_greater_than_np_is_refused_clearly(tmp_path):
    with pytest.raises(ConfigError, match=r"Nc.*exceeds the prediction horizon"):
        load_scenario(write(tmp_path, "[mpc]\nNp = 5\nNc = 6\n"))


def test_bad_choice_lists_the_choices(tmp_path):
    with pytest.raises(ConfigError, match=r"controller.*one of"):
        load_scenario(write(tmp_path, 'controller = "pid"\n'))


def test_cli_reports_a_bad_scenario_in_one_line(tmp_path):
    p = write(tmp_path, "[mpc]\nNc = 20\n")
    out = cloudwing("sim", "--scenario", p, timeout=60)
    assert out.returncode == 2
    assert "Traceback" not in out.stderr
    assert out.stderr.strip().count("\n") == 0 and "mpc.Nc" in out.stderr


def test_cli_set_override_is_validated():
    out = cloudwing("sim", "--set", "mpc.Np=0", timeout=60)
    assert out.returncode == 2 and "mpc.Np" in out.stderr and "Traceback" not in out.stderr


def test_a_bad_set_is_blamed_on_set_not_on_the_scenario_file():
    """Issue #11: `--set mpc.qy_thta=0.1` names --set."""
    from tests.distributed import cloudwing

    out = cloudwing("sim", "--set", "mpc.qy_thta=0.1", "--duration-s", "1")
    assert out.returncode == 2 and out.stderr.count("\n") == 1
    assert "--set: 'mpc.qy_thta' is not a known setting" in out.stderr
    assert "paper.toml" not in out.stderr



@pytest.mark.parametrize("argv,says", [
    (["--set", "nosuch.x=1"], "--set: 'nosuch' is not a known setting"),
    (["--set", "mpc=1"], "--set: 'mpc' must be a table"),
    (["--duration-s", "0"], "command line: '--duration-s' must be > 0.0"),
    (["--duration-s", "0.01"], "command line: '--duration-s' must be at least one tick"),
    (["--duration-s", "nan"], "command line: '--duration-s' must be finite"),
    (["--set", "flight.airframe=foo"], "--set: 'flight.airframe' = 'foo' is neither a file "
     "nor a packaged airframe"),
])
def test_a_bad_flag_is_blamed_on_the_flag(argv, says):
    """A newcomer's check: an unknown --set section, and a --duration-s out of range or of
    no tick at all (which ended in a traceback), named the scenario file."""
    from tests.distributed import cloudwing

    out = cloudwing("sim", *argv)
    assert out.returncode == 2 and out.stderr.count("\n") == 1, out.stderr
    assert says in out.stderr and "paper.toml" not in out.stderr, out.stderr


@pytest.mark.parametrize("action,has,lacks", [
    (("relay", "set"), ["--profile", "--keys", "--fleet"], ["--duration-s", "--seed",
                                                             "--controller", "--mcap"]),
    (("relay", "status"), ["--connect", "--keys"], ["--profile", "--duration-s", "--mcap"]),
    (("cloud", "set"), ["--set", "--at-tick", "--keys"], ["--duration-s", "--standby"]),
])
def test_operator_actions_have_their_own_help(action, has, lacks):
    """Issue #13: `relay set` and `relay status` printed the whole relay help with flight
    flags; each operator action lists only what reaching its node needs."""
    from cloudwing.deploy.cli.main import parse
    from tests.distributed import cloudwing

    out = cloudwing(*action, "--help")
    assert out.returncode == 0 and f"cloudwing {action[0]} {action[1]}" in out.stdout
    for flag in has:
        assert flag in out.stdout, flag
    for flag in lacks:
        assert flag not in out.stdout, flag
    required = {("relay", "set"): ["--profile", "p"], ("cloud", "set"): ["--set", "mpc.Nc=5"]
                }.get(action, [])
    bad = cloudwing(*action, *required, "--duration-s", "5")
    assert bad.returncode == 2 and "unrecognized arguments: --duration-s" in bad.stderr
    args = parse([*action, *required, "--keys", "K"])
    assert args.action == action[1] and args.keys == "K" and args.mode  # node's defaults


def test_a_missing_base_scenario_or_airframe_is_named(tmp_path):
    """The names a user gave, in the errors (a review of the newcomer fixes)."""
    from cloudwing.common.airframe import airframe_path

    p = tmp_path / "x.toml"
    p.write_text('extends = "nosuch"\n')
    with pytest.raises(ConfigError, match=r"x.toml: 'extends' = 'nosuch': is neither a file"):
        load_scenario(str(p))
    with pytest.raises(ConfigError, match=r"'flight.airframe' = 'nosuch' is neither a file "
                       r"nor a packaged airframe"):
        airframe_path("nosuch")


def test_a_check_across_keys_names_the_file_and_the_set():
    """A --set that breaks a check across keys of its section (the error's key is the
    other one): both the file and the --set are named."""
    from tests.distributed import cloudwing

    out = cloudwing("sim", "--set", "reference.altitude_times_s=[0,5]")
    assert out.returncode == 2 and out.stderr.count("\n") == 1, out.stderr
    assert "paper.toml with --set reference.altitude_times_s: 'reference.altitude_values_m'" \
        in out.stderr, out.stderr
