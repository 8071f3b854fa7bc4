"""argparse types of the programs' numeric options: a number in a closed (or left-open) range,
refused with a message that names the option, its range and its unit."""
from __future__ import annotations

import argparse
import math

__all__ = ["number_arg"]


def number_arg(flag: str, lo: float, hi: float, *, unit: str = "", whole: bool = False, open_low: bool = False):
    """The ``type=`` of ``flag``: ``text`` as a float (an int when ``whole``) in [lo, hi] ((lo, hi]
    when ``open_low``), else ``argparse.ArgumentTypeError``: "--x needs a number in Hz, got 'a'",
    "--x must be in [100, 20000] Hz, got '1'"."""
    kind = "a whole number" if whole else "a number"
    in_unit = f" in {unit}" if unit else ""
    span = f"{'(' if open_low else '['}{lo:g}, {hi:g}]" + (f" {unit}" if unit else "")

    def parse(text: str):
        try:
            v = int(text) if whole else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{flag} needs {kind}{in_unit}, got {text!r}") from None
        low_ok = v > lo if open_low else v >= lo
        if not (math.isfinite(v) and low_ok and v <= hi):
            raise argparse.ArgumentTypeError(f"{flag} must be in {span}, got {text!r}")
        return v

    parse.__name__ = f"number_arg({flag})"
    return parse
