#!/usr/bin/env python
"""Reproduce the paper's synthetic experiment (digest §6): figures, metrics JSON and a table.

    python scripts/reproduce_paper.py --json OUT.json [--out DIR] [--seeds 200]
"""

from __future__ import annotations

import argparse
import sys

from torchhand.cli.demo import add_arguments, run


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1],
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    add_arguments(ap)
    return run(ap.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
