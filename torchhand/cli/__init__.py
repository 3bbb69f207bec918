"""The ``torchhand`` command line. Each command is a thin module; numerics live elsewhere."""

from __future__ import annotations

import argparse
import sys

__all__ = ["main"]


def main(argv: list[str] | None = None) -> int:
    from . import demo

    ap = argparse.ArgumentParser(prog="torchhand", description="Pose and individual shape of an "
                                 "articulated hand from monocular silhouettes.")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")
    p = sub.add_parser("demo", help="the paper's synthetic experiment on bundled settings",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    demo.add_arguments(p)
    p.set_defaults(func=demo.run)
    args = ap.parse_args(argv)
    if not getattr(args, "func", None):
        ap.print_help()
        return 2
    try:
        return args.func(args)
    except KeyboardInterrupt:
        print("torchhand: interrupted", file=sys.stderr)
        return 130
    except (ValueError, TypeError, OSError) as e:
        print(f"torchhand {args.command}: {str(e).splitlines()[0]}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
