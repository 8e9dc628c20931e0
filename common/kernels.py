"""numba's ``njit``, compiled into a cache that an edit cannot leave stale.

numba keys a cached kernel on its own file's time stamp only: ``cloud._correct_axes`` holds
``kfln._correct``, which holds ``smallmat``'s products, so an edit of ``kfln.py`` alone
would leave ``cloud.py``'s cached machine code flying the old filter, silently.  Every
kernel module imports ``njit`` from here; the first import points numba's cache at a
directory named after the contents of every kernel source together (a user's own
``NUMBA_CACHE_DIR`` wins), so any edit of any kernel compiles all of them afresh.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import time
from pathlib import Path

KERNEL_DIRS = ("common", "cloud_node", "uav_node", "netem")
STALE_AFTER_S = 7 * 86400      # an unused cache of older sources is removed after a week


def kernel_digest(root: Path) -> str:
    """Hash of every source under ``root``'s kernel folders that compiles with numba."""
    h = hashlib.sha1()
    for d in KERNEL_DIRS:
        for f in sorted((root / d).glob("*.py")):
            text = f.read_bytes()
            if b"@njit" in text:
                h.update(f.name.encode() + b"\0" + text)
    return h.hexdigest()[:12]


def _cache_dir() -> Path:
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "cloudwing" / "numba" / kernel_digest(Path(__file__).resolve().parents[1])


def _use(path: Path) -> None:
    """Point numba (and the processes this one starts) at ``path``; prune old caches."""
    try:
        fresh = not path.exists()
        path.mkdir(parents=True, exist_ok=True)
        os.utime(path)          # in use: not pruned by another version's first run
    except OSError:
        return                  # not writable: numba's own default (__pycache__) it is
    if fresh:
        now = time.time()
        for old in path.parent.iterdir():
            try:
                if old != path and now - old.stat().st_mtime > STALE_AFTER_S:
                    shutil.rmtree(old, ignore_errors=True)
            except OSError:
                pass
    os.environ["NUMBA_CACHE_DIR"] = str(path)


if "NUMBA_CACHE_DIR" not in os.environ:
    _use(_cache_dir())

from numba import config as _config  # noqa: E402  (reads NUMBA_CACHE_DIR: after it is set)
from numba import njit  # noqa: E402

if os.environ.get("NUMBA_CACHE_DIR"):
    _config.CACHE_DIR = os.environ["NUMBA_CACHE_DIR"]   # numba imported before us

__all__ = ["njit", "kernel_digest"]
