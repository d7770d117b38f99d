"""How often a repeated warning is logged (shell): a flood of bad input must not flood the log."""

from __future__ import annotations


def worth_logging(n: int) -> bool:
    """Whether the ``n``-th occurrence of a counted refusal is logged: the 1st, 2nd, 4th, 8th, ...
    (each with the count so far, so the log still says how many)."""
    return n > 0 and n & (n - 1) == 0


__all__ = ["worth_logging"]
