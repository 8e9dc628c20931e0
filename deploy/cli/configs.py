"""``cloudwing configs``: the packaged files a user edits or deploys, from any install.

The README points at files in the source tree (Zenoh configs, the Foxglove layout, the
netns script, the scenarios, loss profiles and the airframe); a ``pip install`` has them
only inside the package.  This lists them, or copies them into a directory to start from.
"""

from __future__ import annotations

import argparse
import shutil
from importlib import resources
from pathlib import Path

from cloudwing.common.errors import ConfigError

# package -> (pattern, where it goes under --out)
PACKAGED = (("cloudwing.deploy.launch", "zenoh/*.json5", "zenoh"),
            ("cloudwing.deploy.launch", "*.sh", "."),
            ("cloudwing.deploy.foxglove", "*.json", "foxglove"),
            ("cloudwing.scenarios", "*.toml", "scenarios"),
            ("cloudwing.netem.profiles", "*.toml", "profiles"),
            ("cloudwing.common.airframes", "*.toml", "airframes"))


def packaged_files() -> list[tuple[Path, str]]:
    """(installed path, relative destination) of every packaged file."""
    out = []
    for pkg, pattern, dest in PACKAGED:
        root = Path(str(resources.files(pkg)))
        for p in sorted(root.glob(pattern)):
            out.append((p, str(Path(dest) / p.name)))
    return out


def run(args: argparse.Namespace) -> int:
    files = packaged_files()
    if not files:
        raise ConfigError("installation", "<package data>", "no packaged file found; "
                          "reinstall cloudwing")
    if args.out is None:
        for src, rel in files:
            print(f"{rel:34s} {src}")
        print("(copy them with `cloudwing configs --out DIR`)")
        return 0
    out = Path(args.out)
    clash = [rel for _, rel in files if (out / rel).exists()]
    if clash and not args.force:
        raise ConfigError("command line", "--out", f"{out} already has {clash[0]} (and "
                          f"{len(clash) - 1} more); --force replaces them")
    for src, rel in files:
        (out / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(src, out / rel)
    print(f"wrote {len(files)} files into {out}/ (zenoh/, foxglove/, scenarios/, profiles/, "
          "airframes/, netns-flight.sh)")
    return 0
