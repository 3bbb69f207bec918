"""The ``torchhand`` command line. Each command is a thin module; numerics live elsewhere.

Exit codes: 0 done; 1 the work failed (a one-line reason on stderr, or some sequences failed);
2 bad command-line usage; 130 interrupted.
"""

from __future__ import annotations

import argparse
import sys

__all__ = ["main"]


class _Parser(argparse.ArgumentParser):
    """Usage errors as one line on stderr (the full usage stays behind ``--help``)."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


class _Help(argparse.RawDescriptionHelpFormatter):
    """The command's whole docstring as its description; defaults shown where they say
    something (not None, False or empty, and not already in the text)."""

    def _get_help_string(self, action):
        text = action.help or ""
        if "default" in text or action.default in (None, False, [], argparse.SUPPRESS):
            return text
        return f"{text} (default: %(default)s)"


def build_parser() -> argparse.ArgumentParser:
    from . import bench, demo, evaluate, fit, plot, synth

    ap = _Parser(prog="torchhand", description="Pose and individual shape of an articulated "
                 "hand from monocular silhouettes or keypoints, with an uncertainty for every "
                 "parameter.")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name, mod in (("demo", demo), ("synth", synth), ("fit", fit), ("eval", evaluate),
                      ("plot", plot), ("bench", bench)):
        p = sub.add_parser(name, help=mod.HELP, description=mod.__doc__.strip(),
                           formatter_class=_Help)
        mod.add_arguments(p)
        p.set_defaults(func=mod.run)
    return ap


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    try:
        args = ap.parse_args(argv)
    except SystemExit as e:  # --help (0) or a usage error (2): a code, for callers in Python
        return int(e.code or 0)
    if not getattr(args, "func", None):
        ap.print_help()
        return 2
    try:
        return args.func(args)
    except KeyboardInterrupt:
        print(f"torchhand {args.command}: interrupted (finished results are kept)",
              file=sys.stderr)
        return 130
    except (ValueError, TypeError, OSError, ImportError, KeyError, RuntimeError) as e:
        msg = str(e).strip().splitlines()
        msg = msg[0] if msg else type(e).__name__
        if isinstance(e, KeyError):
            msg = msg.strip("'\"")
        print(f"torchhand {args.command}: {msg}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
