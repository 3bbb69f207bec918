"""Small pieces the commands share."""

from __future__ import annotations

import sys


def say(args):
    """A printer to stderr, silent with ``--quiet``."""
    if getattr(args, "quiet", False):
        return lambda s: None
    return lambda s: print(s, file=sys.stderr, flush=True)
