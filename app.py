"""qpctrl's browser UI: drag task targets and watch the closed chain follow (viser).

    python app.py [--host 127.0.0.1] [--port 8080] [--scenario point_to_point ...] [--rate 100]
                  [--allow-origin ORIGIN ...]

The UI itself is :mod:`qpctrl.ui` (:class:`~qpctrl.ui.App`, over a browser-free
:class:`~qpctrl.ui.Session`); this script starts it. Only the UI's own page may drive it
(``--allow-origin`` for a proxy's), and its Scenario dropdown offers the shipped scenarios and the
files ``--scenario`` names (docs/reliability.md, "The UI's security model").
"""

from __future__ import annotations

from qpctrl.ui import App, Session, main
from qpctrl.ui.app import PORT, RATE
from qpctrl.ui.session import MAX_SPEED, MAX_TURN

__all__ = ["MAX_SPEED", "MAX_TURN", "PORT", "RATE", "App", "Session", "main"]

if __name__ == "__main__":
    raise SystemExit(main())
