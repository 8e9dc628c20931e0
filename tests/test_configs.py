"""Issue #13: the configs the README points at reach a `pip install` user, and the wheel
installs one import package, ``cloudwing``, that collides with no other distribution."""

from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from cloudwing.deploy.cli.configs import packaged_files
from tests.distributed import cloudwing

ROOT = Path(__file__).resolve().parents[1]


def test_configs_copies_every_packaged_file_and_refuses_to_overwrite(tmp_path):
    out = tmp_path / "cfg"
    r = cloudwing("configs", "--out", str(out))
    assert r.returncode == 0, r.stderr
    for src, rel in packaged_files():
        assert (out / rel).read_bytes() == src.read_bytes(), rel
    for rel in ("zenoh/router.json5", "zenoh/client.json5", "netns-flight.sh",
                "foxglove/cloudwing.json",
                "scenarios/paper.toml", "scenarios/recommended.toml", "profiles/lossless.toml",
                "airframes/ultrastick25e.toml"):
        assert (out / rel).is_file(), rel
    assert os.access(out / "netns-flight.sh", os.X_OK)
    again = cloudwing("configs", "--out", str(out))
    assert again.returncode == 2 and "--force" in again.stderr and "Traceback" not in again.stderr
    assert cloudwing("configs", "--out", str(out), "--force").returncode == 0
    listing = cloudwing("configs")
    assert listing.returncode == 0 and "zenoh/router.json5" in listing.stdout


@pytest.mark.slow
def test_the_wheel_holds_the_configs(tmp_path):
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", str(ROOT), "--no-deps", "-q",
                        "-w", str(tmp_path)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    (wheel,) = tmp_path.glob("cloudwing-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for src, _ in packaged_files():
        inside = "cloudwing/" + src.resolve().relative_to(ROOT).as_posix()
        assert inside in names, inside
    # one import package: nothing named common, deploy, scenarios ... at the top
    assert {n.split("/")[0] for n in names} == {"cloudwing", "cloudwing-0.1.0.dist-info"}
    assert "cloudwing/__init__.py" not in names       # a namespace package, no folder
    entry = zipfile.ZipFile(wheel).read("cloudwing-0.1.0.dist-info/entry_points.txt").decode()
    assert "cloudwing = cloudwing.deploy.cli.main:main" in entry
    # the installed wheel, with the source tree and its editable install out of reach
    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)
    probe = f"""
import sys
sys.meta_path[:] = [f for f in sys.meta_path if "editable" not in repr(f).lower()]
sys.path.insert(0, {str(site)!r})
import importlib
for name in ("common", "deploy", "scenarios", "netem", "uav_node", "cloud_node"):
    try:
        print("COLLIDES", importlib.import_module(name))
    except ModuleNotFoundError:
        pass
import cloudwing.deploy.cli.main as m
assert m.__file__.startswith({str(site)!r}), m.__file__
sys.exit(m.main(sys.argv[1:]))
"""
    # numba keys its cache on the kernels' file paths, so the wheel's copy would compile
    # every kernel afresh (about a minute of this test); the compiled kernels are flown
    # by the rest of the suite, the wheel's check is of its files and imports (a fault
    # that shows only when numba compiles from the wheel's location would go unseen)
    env = {**os.environ, "NUMBA_DISABLE_JIT": "1"}

    def run(*argv: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-c", probe, *argv], cwd=tmp_path, env=env,
                              capture_output=True, text=True, timeout=300)
    listing = run("configs")
    assert listing.returncode == 0, listing.stderr[-2000:]
    assert "COLLIDES" not in listing.stdout and "zenoh/router.json5" in listing.stdout
    flight = run("sim", "--duration-s", "1", "--loss-rate", "0.3")
    assert flight.returncode == 0, flight.stderr[-2000:]
    assert "stable" in flight.stdout


def test_the_bytecode_step_reaches_every_module_of_the_package():
    """`make`'s install skips pip's byte-compile and runs deploy/bytecode.py instead: its
    list must hold every module file of the user-fixed folders (an editable install's
    namespace hides them from a plain walk of ``cloudwing``), or those modules would
    compile again in every node where bytecode writing is off."""
    import tomllib

    from cloudwing.deploy.bytecode import cloudwing_modules

    root = Path(__file__).resolve().parents[1]
    dirs = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"][
        "package-dir"]
    on_disk = set()
    for package, folder in dirs.items():
        for f in (root / folder).rglob("*.py"):
            rel = f.relative_to(root / folder).with_suffix("")
            on_disk.add(".".join([package, *(p for p in rel.parts if p != "__init__")]))
    listed = set(cloudwing_modules())
    assert len(on_disk) > 50 and on_disk <= listed, sorted(on_disk - listed)
