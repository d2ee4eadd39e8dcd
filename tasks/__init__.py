"""qpctrl.tasks."""
