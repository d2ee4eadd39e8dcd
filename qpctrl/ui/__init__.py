"""qpctrl's browser UI (viser): :class:`App` (the server, the scene, the panel and the control
loop) over a :class:`Session` (the state and logic, usable without a browser)."""

from .app import App, main
from .session import Mode, Readouts, Session, Settings, World, build_world, modes_for, pose_dof

__all__ = ["App", "Mode", "Readouts", "Session", "Settings", "World", "build_world", "main",
           "modes_for", "pose_dof"]  # fmt: skip
