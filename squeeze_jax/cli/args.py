"""Argument types the command lines share (``argparse`` ``type=`` callables)."""

from __future__ import annotations

import argparse

import numpy as np

__all__ = ["int_at_least", "positive"]


def positive(s: str) -> float:
    """A finite number > 0."""
    try:
        v = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"a number, got {s!r}") from None
    if not (np.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"a finite number > 0, got {s!r}")
    return v


def int_at_least(lo: int):
    """An integer >= ``lo``."""

    def parse(s: str) -> int:
        try:
            v = int(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"an integer, got {s!r}") from None
        if v < lo:
            raise argparse.ArgumentTypeError(f"an integer >= {lo}, got {v}")
        return v

    return parse
