"""qpctrl's version."""

__version__ = "0.1.0"
"""The package's version."""
