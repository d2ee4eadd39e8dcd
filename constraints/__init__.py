"""qpctrl.constraints."""
