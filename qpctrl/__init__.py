"""qpctrl: an optimisation-based QP whole-arm controller for two arms holding one object."""

from __future__ import annotations

__version__ = "0.1.0"
