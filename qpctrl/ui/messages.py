"""The UI's messages, queued by importance: conditions that hold now (paused, a joint at its
limit, a task softened, chatter, a target out of reach) and events that are shown for a while
(a refused input, a scenario loaded). The panel shows them all, the most important first."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

#: importance levels, most important last
LEVELS = ("info", "warning", "error")
#: how long an event stays on the board (s)
EVENT_SECONDS = 8.0


@dataclass(frozen=True)
class Message:
    key: str  #: one message per key: a newer one replaces it
    level: str  #: one of :data:`LEVELS`
    text: str
    since: float  #: time.monotonic() when posted
    until: float | None  #: expiry (None: until cleared)


class MessageBoard:
    """Messages by key; thread-safe. :meth:`hold` sets a condition (kept until :meth:`clear`),
    :meth:`post` an event (kept :data:`EVENT_SECONDS`)."""

    def __init__(self) -> None:
        self._messages: dict[str, Message] = {}
        self._lock = threading.Lock()

    def hold(self, key: str, level: str, text: str) -> None:
        """A condition that holds now (replaces the key's message, keeps its start time)."""
        self._put(key, level, text, None)

    def post(self, key: str, level: str, text: str, seconds: float = EVENT_SECONDS) -> None:
        """An event, shown for ``seconds``."""
        self._put(key, level, text, time.monotonic() + seconds)

    def clear(self, key: str) -> None:
        with self._lock:
            self._messages.pop(key, None)

    def clear_prefix(self, prefix: str) -> None:
        with self._lock:
            for key in [k for k in self._messages if k.startswith(prefix)]:
                del self._messages[key]

    def current(self) -> list[Message]:
        """The messages in force, the most important first, then the newest."""
        now = time.monotonic()
        with self._lock:
            for key in [
                k for k, m in self._messages.items() if m.until is not None and m.until < now
            ]:
                del self._messages[key]
            out = list(self._messages.values())
        return sorted(out, key=lambda m: (-LEVELS.index(m.level), -m.since))

    def texts(self) -> list[str]:
        return [m.text for m in self.current()]

    def _put(self, key: str, level: str, text: str, until: float | None) -> None:
        if level not in LEVELS:
            raise ValueError(f"level: expected one of {LEVELS}, got {level!r}")
        with self._lock:
            old = self._messages.get(key)
            since = old.since if old is not None and old.text == text else time.monotonic()
            self._messages[key] = Message(key, level, text, since, until)
