"""simbridge: the world of the co-simulation (traffic, time, radio range, recording, analysis)."""

__version__ = "0.1.0"
