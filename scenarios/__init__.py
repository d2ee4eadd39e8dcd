"""qpctrl.scenarios."""
