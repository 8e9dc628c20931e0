"""``cloudwing`` command line: one entry point, one subcommand per job.

User mistakes (bad files, values, impossible trims) print one line and exit 2; the
heavy modules are imported only by the subcommand that needs them.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence

from common.errors import CloudwingError

Handler = Callable[[argparse.Namespace], int]


def _trim_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("trim", help="solve the steady trim and print the linear models",
                       description="Solve the steady wings-level trim of the airframe, "
                       "linearise about it and discretise with zero-order hold at Ts.")
    p.add_argument("--airspeed-mps", type=float, default=17.0, help="true airspeed (default 17)")
    p.add_argument("--altitude-m", type=float, default=100.0, help="altitude (default 100)")
    p.add_argument("--gamma-rad", type=float, default=0.0, help="flight-path angle (default 0)")
    p.add_argument("--ts-s", type=float, default=0.02, help="sample time (default 0.02)")
    p.add_argument("--altitude-form", choices=("paper", "full"), default="paper",
                   help="altitude row: the paper's z_dot = -Va*theta (default) or full kinematics")
    p.add_argument("--airframe", default=None, help="airframe TOML (default: UltraStick-25e)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(handler=_lazy("deploy.cmd_trim", "run"))


def _lazy(module: str, func: str) -> Handler:
    def call(args: argparse.Namespace) -> int:
        import importlib

        return int(getattr(importlib.import_module(module), func)(args) or 0)
    return call


PARSERS: list[Callable[[argparse._SubParsersAction], None]] = [_trim_parser]


def register(fn: Callable[[argparse._SubParsersAction], None]) -> None:
    PARSERS.append(fn)


def build_parser() -> argparse.ArgumentParser:
    from deploy import commands  # noqa: F401  (registers the other subcommands)

    parser = argparse.ArgumentParser(
        prog="cloudwing",
        description="Fly a fixed-wing UAV from the Cloud over a lossy network.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for fn in PARSERS:
        fn(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.handler(args)
    except CloudwingError as exc:
        print(f"cloudwing {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"cloudwing {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0


if __name__ == "__main__":
    sys.exit(main())
