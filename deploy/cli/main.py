"""``cloudwing`` command line: one entry point, one subcommand per job.

User mistakes (bad files, values, impossible trims) print one line and exit 2; the
heavy modules are imported only by the subcommand that needs them.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

from cloudwing.common.errors import CloudwingError


def build_parser() -> argparse.ArgumentParser:
    from cloudwing.deploy.cli.parsers import SUBCOMMANDS

    parser = argparse.ArgumentParser(
        prog="cloudwing",
        description="Fly a fixed-wing UAV from the Cloud over a lossy network.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for fn in SUBCOMMANDS:
        fn(sub)
    return parser


def parse(argv: Sequence[str] | None) -> argparse.Namespace:
    """The command line; an operator action (``relay set|status``, ``cloud set``) by its
    own parser, on top of its node command's defaults."""
    from cloudwing.deploy.cli.parsers import OPERATOR_ACTIONS, operator_parser

    parser = build_parser()
    a = list(sys.argv[1:] if argv is None else argv)
    if len(a) >= 2 and (a[0], a[1]) in OPERATOR_ACTIONS:
        args = parser.parse_args(a[:1])
        operator_parser(a[0], a[1]).parse_args(a[2:], namespace=args)
        args.action = a[1]
        return args
    return parser.parse_args(a)


def main(argv: Sequence[str] | None = None) -> int:
    args = parse(argv)
    try:
        rc = args.handler(args) or 0
    except CloudwingError as exc:
        print(f"cloudwing {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:          # a file the user named cannot be read or written
        print(f"cloudwing {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"cloudwing {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0
    transport = sys.modules.get("cloudwing.common.transport")
    if transport is not None and transport.SESSIONS_LEFT_OPEN:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(rc)        # everything is written; do not wait on a stuck Zenoh runtime
    return rc


if __name__ == "__main__":
    sys.exit(main())
