"""Issue #8: keys as a user expects them, and no flight without them unless asked."""

from __future__ import annotations

import stat

from tests.distributed import cloudwing


def test_a_node_without_keys_refuses_to_start_with_one_line(tmp_path):
    out = cloudwing("uav", "--duration-s", "1", "--connect", "tcp/127.0.0.1:1")
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert "--keys" in out.stderr and "--insecure" in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1


def test_keys_are_made_once_private_and_checked_against_the_uav_id(tmp_path):
    d = tmp_path / "k"
    out = cloudwing("keys", "--out", str(d), "--uav-id", "uav7")
    assert out.returncode == 0, out.stderr
    for name in ("link", "hop", "relay", "operator"):
        p = d / f"{name}.key"
        assert stat.S_IMODE(p.stat().st_mode) == 0o600
        assert len(bytes.fromhex(p.read_text().strip())) == 32
    again = cloudwing("keys", "--out", str(d))
    assert again.returncode == 2 and "--force" in again.stderr
    wrong = cloudwing("cloud", "--keys", str(d), "--max-ticks", "1")
    assert wrong.returncode == 2 and "uav7" in wrong.stderr
    (d / "link.key").write_text("zz\n")
    bad = cloudwing("cloud", "--keys", str(d), "--uav-id", "uav7", "--max-ticks", "1")
    assert bad.returncode == 2 and "not a hex key" in bad.stderr


def test_the_scenario_can_name_the_keys_and_insecure_says_so(tmp_path):
    d = tmp_path / "k"
    assert cloudwing("keys", "--out", str(d)).returncode == 0
    (d / "relay.key").unlink()                    # the UAV needs it: proves it read d
    out = cloudwing("uav", "--duration-s", "1", "--set", f"network.keys_dir='{d}'")
    assert out.returncode == 2 and "relay.key" in out.stderr, out.stderr
    both = cloudwing("uav", "--insecure", "--keys", str(d), "--duration-s", "1")
    assert both.returncode == 2 and "exclude" in both.stderr
