"""Two ObuCores driven side by side, for the security tests that need an honest sender."""

from __future__ import annotations

from obu.core.obu_core import ObuCore


def cruise(a: ObuCore, b: ObuCore, k0: int, k1: int) -> None:
    """Steps k0 .. k1-1 of 0.1 s: a on carriageway 0, b 100 m ahead on carriageway 1, both at
    28 m/s; b hears a's broadcasts (a hears nothing)."""
    for k in range(k0, k1):
        t = round(k * 0.1, 3)
        a.on_sample(t, 28.0, 1000.0 + 28.0 * t, 0)
        b.on_sample(t, 28.0, 1100.0 + 28.0 * t, 1)
        if a.cycle_due(t):
            pa, _ = a.on_cycle(t)
            b.on_cycle(t)
            b.on_packet(t, pa)
