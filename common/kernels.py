"""numba's ``njit``, compiled into a cache that an edit cannot leave stale.

numba keys a cached kernel on its own file's time stamp only, and it bakes the module
constants a kernel reads into its machine code: ``tick_kernel._correct_axes`` holds
``kfln._correct`` (which holds ``smallmat``'s products) and reads ``measurement.Y_*``,
so an edit of ``kfln.py`` or ``measurement.py`` alone would leave ``tick_kernel.py``'s
cached code flying the old filter, silently.  Every kernel module imports ``njit`` from here; the
first import points numba's cache at a directory named after the contents of every
source of the packages kernels live in, so any edit there compiles them all afresh.  A
``NUMBA_CACHE_DIR`` of the user's own wins (one this module exported to a parent process
is not the user's: it is recomputed).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

KERNEL_DIRS = ("common", "cloud_node", "uav_node", "netem")
STALE_AFTER_S = 7 * 86400      # an unused cache of older sources is removed after a week
_OURS = "CLOUDWING_NUMBA_CACHE_DIR"   # what this module exported (not the user's choice)


def kernel_sources(root: Path) -> list[tuple[str, Path]]:
    """(folder, file) of every source under ``root``'s kernel folders (a kernel's callees
    and the constants it reads are there too), in a fixed order."""
    return [(d, f) for d in KERNEL_DIRS for f in sorted((root / d).glob("*.py"))]


def kernel_digest(root: Path) -> str:
    """Hash of the contents of every kernel source under ``root``."""
    h = hashlib.sha1()
    for d, f in kernel_sources(root):
        h.update(f"{d}/{f.name}".encode() + b"\0" + f.read_bytes())
    return h.hexdigest()[:12]


def _bases() -> list[Path]:
    out = []
    try:
        out.append(Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
                   / "cloudwing" / "numba")
    except RuntimeError:            # no home directory to be found
        pass
    uid = os.getuid() if hasattr(os, "getuid") else "user"
    out.append(Path(tempfile.gettempdir()) / f"cloudwing-numba-{uid}")
    return out


def _use(digest: str) -> None:
    """Point numba (and the processes this one starts) at the cache of ``digest`` in the
    first writable place; prune that place's caches unused for a week."""
    for base in _bases():
        path = base / digest
        try:
            fresh = not path.exists()
            path.mkdir(parents=True, exist_ok=True)
            os.utime(path)          # in use: not pruned by another version's first run
        except OSError:
            continue
        if fresh:
            now = time.time()
            for old in base.iterdir():
                try:
                    if old != path and now - old.stat().st_mtime > STALE_AFTER_S:
                        shutil.rmtree(old, ignore_errors=True)
                except OSError:
                    pass
        os.environ["NUMBA_CACHE_DIR"] = os.environ[_OURS] = str(path)
        return


if os.environ.get("NUMBA_CACHE_DIR") in (None, "", os.environ.get(_OURS)):
    _use(kernel_digest(Path(__file__).resolve().parents[1]))

from numba import config as _config  # noqa: E402  (reads NUMBA_CACHE_DIR: after it is set)
from numba import njit  # noqa: E402

if os.environ.get("NUMBA_CACHE_DIR"):
    _config.CACHE_DIR = os.environ["NUMBA_CACHE_DIR"]   # numba imported before us


def _warm_mark(root: Path | None = None) -> Path | None:
    """The file that says every kernel of these sources is in the cache (written by
    ``cloudwing warm`` once it has compiled them all).  numba keys a cached kernel on its
    source file's path and stamp (mtime, size) and on the CPU, so the mark does too: a
    second checkout, a reinstall, a touched file or another CPU sharing the cache is not
    taken for warm."""
    import numba
    from llvmlite import binding

    d = os.environ.get("NUMBA_CACHE_DIR")
    if not d:
        return None
    root = root or Path(__file__).resolve().parents[1]
    h = hashlib.sha1(f"{sys.version_info[:2]} {numba.__version__} "
                     f"{binding.get_host_cpu_name()} {binding.get_host_cpu_features().flatten()}"
                     .encode())
    for _, f in kernel_sources(root):
        st = f.stat()
        h.update(f"{f}\0{st.st_mtime_ns}\0{st.st_size}\0".encode())
    return Path(d) / f"warm-{h.hexdigest()[:16]}"


def is_warm() -> bool:
    """Whether a node may expect to load its kernels, not compile them (a minute each)."""
    mark = _warm_mark()
    return mark is not None and mark.exists()


def say_if_cold(node: str) -> None:
    """A node's line, before it compiles what the cache lacks (its peers wait meanwhile)."""
    if not is_warm():
        print(f"[{node}] the kernels' cache is not marked warm: compiling what it lacks (a "
              "minute or two if it holds nothing; `cloudwing warm` does it ahead)",
              file=sys.stderr, flush=True)


def mark_warm() -> str:
    """Mark the cache warm; why it could not, or ""."""
    mark = _warm_mark()
    if mark is None:
        return "no cache directory"
    try:
        mark.touch()
    except OSError as exc:          # a read-only cache: the nodes compile, as before
        return f"{mark.parent}: {exc.strerror or exc}"
    return ""


__all__ = ["njit", "kernel_digest", "kernel_sources", "is_warm", "mark_warm", "say_if_cold"]
