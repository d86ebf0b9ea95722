"""argparse value types the command lines share (``swooper-rt``, ``swooper-rt eval``)."""

from __future__ import annotations

import argparse


def seed_value(text: str) -> int:
    """A ``--seed``: a whole number 0 .. 2**63 - 1 (NumPy's generators take no negative)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if not 0 <= value < 2**63:
        raise argparse.ArgumentTypeError(f"expected 0 or more, got {value}")
    return value
