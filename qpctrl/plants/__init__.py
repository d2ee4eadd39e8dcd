"""Independent plants that qpctrl's controllers can drive (issue 32)."""
