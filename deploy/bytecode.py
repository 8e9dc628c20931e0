"""Byte-compile what cloudwing imports, once, right after it is installed.

``pip install`` byte-compiles every module of every package it installs: 40 of the 70 s
a fresh ``make`` spent installing here, most of it in parts of scipy, numba and
matplotlib that nothing imports.  The Makefile installs with ``--no-compile`` and then
runs this, which imports every cloudwing module and the third-party modules they (and
the suite) import lazily, so their bytecode is written once (about 9 s).  It runs with
bytecode writing on even where the environment turns it off (PYTHONDONTWRITEBYTECODE):
a node that starts without bytecode for numba and scipy spends seconds compiling them
again, every time.  A module this misses still imports, compiling on the fly (and, with
bytecode writing off, again in every process).

Run: ``python -m cloudwing.deploy.bytecode`` (the Makefile does).
"""

from __future__ import annotations

import importlib
import os
import pkgutil
import py_compile
import sys
import time

TOP = ("common", "uav_node", "cloud_node", "netem", "deploy", "scenarios")   # as installed
# imported inside functions (reports, views, tests), so not reached by importing modules
LAZY = ("matplotlib.pyplot", "scipy.linalg", "scipy.optimize", "scipy.signal",
        "jsonschema", "hypothesis", "hypothesis.strategies", "pytest", "xdist", "mcap.reader",
        "mcap.writer", "foxglove", "websockets", "websockets.sync.client", "osqp", "orjson",
        "msgpack", "zenoh", "cryptography.x509", "cryptography.hazmat.primitives.serialization",
        "cryptography.hazmat.primitives.asymmetric.ec", "google.protobuf", "dask",
        "dask.distributed")


def cloudwing_modules() -> list[str]:
    """Every module of cloudwing's packages, in a fixed order (``cloudwing`` itself is a
    namespace, which an editable install's finder does not list: its folders are)."""
    out = []
    for top in TOP:
        pkg = importlib.import_module(f"cloudwing.{top}")
        out.append(pkg.__name__)
        out += [i.name for i in pkgutil.walk_packages(pkg.__path__, f"{pkg.__name__}.")]
    return sorted(set(out))


def main() -> int:
    sys.dont_write_bytecode = False          # what this is for, whatever the environment
    os.environ.setdefault("MPLBACKEND", "Agg")
    t0 = time.monotonic()
    missed = []
    for name in [*cloudwing_modules(), *LAZY]:
        try:
            importlib.import_module(name)
        except Exception as exc:     # an optional extra not installed: it compiles later
            missed.append(f"{name} ({type(exc).__name__})")
    try:                 # the nodes' set-up: numba's compiler imports ~80 modules more
        from cloudwing.deploy.launch.zygote import preload

        preload()
    except Exception as exc:
        missed.append(f"the nodes' set-up ({type(exc).__name__})")
    for module in list(sys.modules.values()):   # those imported before the flag was set
        cached, source = getattr(module, "__cached__", None), getattr(module, "__file__", "")
        if cached and source and source.endswith(".py") and not os.path.exists(cached):
            try:
                py_compile.compile(source, cfile=cached, doraise=True)
            except (OSError, py_compile.PyCompileError):
                pass                    # a read-only install: it compiles when imported
    print(f"byte-compiled what cloudwing imports in {time.monotonic() - t0:.0f} s"
          + (f"; not importable here: {', '.join(missed)}" if missed else ""),
          file=sys.stderr, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
