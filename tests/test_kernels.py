"""The compiled kernels' cache follows every kernel source (common/kernels.py): an edit
of a callee's file alone must not leave its caller's cached machine code in use."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

from cloudwing.common.kernels import KERNEL_DIRS, kernel_digest

ROOT = Path(__file__).resolve().parents[1]


def _tree(tmp: Path) -> Path:
    for d in KERNEL_DIRS:
        shutil.copytree(ROOT / d, tmp / d, ignore=shutil.ignore_patterns("__pycache__"))
    return tmp


def test_an_edit_of_a_kernel_its_callee_or_a_constant_it_reads_changes_the_cache(tmp_path):
    root = _tree(tmp_path)
    first = kernel_digest(root)
    assert kernel_digest(root) == first
    for rel in ("cloud_node/kfln.py",          # a callee of tick_kernel._correct_axes
                "common/measurement.py"):      # its Y_* indices, baked into its code
        f = root / rel
        before = kernel_digest(root)
        f.write_text(f.read_text() + "\n# edited\n")
        assert kernel_digest(root) != before, rel
    before = kernel_digest(root)
    (root / "deploy").mkdir()                  # outside the kernel packages: no recompile
    (root / "deploy" / "x.py").write_text("# not a kernel's\n")
    assert kernel_digest(root) == before


def test_a_process_compiles_into_the_cache_named_after_its_sources(tmp_path):
    env = {k: v for k, v in os.environ.items()
           if k not in ("NUMBA_CACHE_DIR", "CLOUDWING_NUMBA_CACHE_DIR")}
    env["XDG_CACHE_HOME"] = str(tmp_path)
    code = ("import os; from cloudwing.common.smallmat import matvec; import numpy as np; "
            "matvec(np.eye(2), np.ones(2)); print(os.environ['NUMBA_CACHE_DIR'])")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                         text=True, timeout=300, check=True).stdout.strip()
    where = Path(out)
    assert where == tmp_path / "cloudwing" / "numba" / kernel_digest(ROOT)
    assert any(where.rglob("*.nbi")), list(where.rglob("*"))
    mine = dict(env, NUMBA_CACHE_DIR=str(tmp_path / "own"))     # a user's own choice wins
    out = subprocess.run([sys.executable, "-c", code], env=mine, capture_output=True,
                         text=True, timeout=300, check=True).stdout.strip()
    assert out == str(tmp_path / "own") and any((tmp_path / "own").rglob("*.nbi"))
    # one this module exported for a parent is not the user's: recomputed, not obeyed
    inherited = dict(env, NUMBA_CACHE_DIR=str(tmp_path / "stale"),
                     CLOUDWING_NUMBA_CACHE_DIR=str(tmp_path / "stale"))
    out = subprocess.run([sys.executable, "-c", code], env=inherited, capture_output=True,
                         text=True, timeout=300, check=True).stdout.strip()
    assert Path(out) == where


def test_without_a_home_the_cache_goes_to_the_temporary_directory(tmp_path):
    env = {k: v for k, v in os.environ.items()
           if k not in ("NUMBA_CACHE_DIR", "CLOUDWING_NUMBA_CACHE_DIR", "XDG_CACHE_HOME")}
    (tmp_path / "home").write_text("")       # a file: no cache can be made under it
    env["HOME"] = str(tmp_path / "home")
    env["TMPDIR"] = str(tmp_path / "tmp")
    (tmp_path / "tmp").mkdir()
    code = "import os; import cloudwing.common.kernels; print(os.environ['NUMBA_CACHE_DIR'])"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                         text=True, timeout=300, check=True).stdout.strip()
    assert Path(out) == tmp_path / "tmp" / f"cloudwing-numba-{os.getuid()}" / kernel_digest(ROOT)
    assert Path(out).is_dir()


def _python(code: str, env: dict[str, str]) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=env, timeout=600)


def test_a_cache_is_warm_once_marked(tmp_path):
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}
    code = ("from cloudwing.common import kernels as k; print(k.is_warm()); "
            "print(repr(k.mark_warm())); print(k.is_warm())")
    out = _python(code, env)
    assert out.returncode == 0 and out.stdout.split() == ["False", "''", "True"], out.stderr
    assert _python(code, env).stdout.split() == ["True", "''", "True"]
    assert [p.name.startswith("warm-") for p in tmp_path.iterdir()] == [True]


def test_the_warm_mark_follows_what_numba_keys_its_cache_on(tmp_path, monkeypatch):
    """numba keys a cached kernel on its file's path and stamp: another checkout of the
    same sources, or a touched file, is not warm."""
    from cloudwing.common.kernels import _warm_mark

    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "cache"))
    here = _warm_mark()
    assert here == _warm_mark()
    copy = _tree(tmp_path / "checkout")
    assert _warm_mark(copy) not in (None, here)
    before = _warm_mark(copy)
    f = copy / "cloud_node" / "kfln.py"
    os.utime(f, ns=(f.stat().st_atime_ns, f.stat().st_mtime_ns + 10**9))
    assert _warm_mark(copy) != before


def test_the_warm_up_flights_call_every_kernel_python_calls():
    """A kernel the warm-up misses compiles in a node while its peers wait (a fresh
    process: the suite's own flights must not have called it first)."""
    from cloudwing.deploy.warm import entry_kernels

    entries = {f"{m}.{n}" for m, names in entry_kernels().items() for n in names}
    for want in ("cloudwing.uav_node.plant.plant_step",
                 "cloudwing.cloud_node.tick_kernel.sensor_tick",
                 "cloudwing.cloud_node.lqg._lq_control"):
        assert want in entries, want            # the finder finds the kernels it should
    assert "cloudwing.common.smallmat.mul" not in entries     # only kernels call it
    out = _python("from cloudwing.deploy import warm; warm.fly_warm_cases(); "
                  "print('missed:', *warm.uncompiled())", dict(os.environ))
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split() == ["missed:"], out.stdout
