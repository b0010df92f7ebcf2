"""racer5: a simulated Comau Racer-5-0.80 as a laboratory for learning robot dynamics."""

__version__ = "0.1.0"
