"""mk-cosim: co-simulation of the MK mobile robot and its sampled controller (FMI 2.0)."""

from __future__ import annotations

__all__ = ["__version__"]

__version__ = "0.1.0"
