"""The UI's security model (docs/reliability.md, "The UI's security model"): who may drive the UI
and what a client may send it.

- **Origins.** The websocket accepts a browser's connection only from the UI's own page
  (:class:`OriginPolicy`); anything else is answered 403 at the handshake, before viser sees the
  connection. A connection without an ``Origin`` header is accepted: browsers always send one on a
  websocket handshake (RFC 6455 §4.1, the Fetch standard), so none means a program (a script, a
  test), which could as well do whatever the user running it can; the threat the check stops is a
  web page open in the user's browser driving the robot's UI on localhost.
- **Inputs.** Every message a client sends passes :class:`ClientInputs` before viser reads it: only
  the messages this UI takes (the camera, the panel's controls, the gizmos, the key commands), each
  field of the type and size it must have, every number finite, a GUI value only for a control that
  exists and of its kind (a dropdown's or a button group's value one of the options the server
  offers); the typed fields' channel (:mod:`qpctrl.ui.fields`) carries only its records (a
  length cap, JSON of the expected shape, a registered field), and a vector field's own value
  updates are drafts, dropped silently (the field's record applies what was typed). A refused
  message is dropped whole: viser never stores it nor sends it to other clients;
  the refusal is named in the UI's messages and in the log. A finite, nonzero quaternion is
  normalised (a browser's gizmo sends unit quaternions up to rounding); a zero, non-finite, short or
  non-numeric one is refused.

viser (1.1) has a hook for neither: its ``WebsockServer`` calls ``websockets.asyncio.server.serve``
from its server thread with its own ``process_request`` (its static files). :func:`guarded_serve`
is the one place this module reaches into that: while :class:`~qpctrl.ui.App` builds its
ViserServer it puts a subclass of ``serve`` in ``websockets.asyncio.server`` that wraps viser's
``process_request`` with the origin check and viser's connection handler with the input filter
(each connection's ``recv``, which viser's message loop calls), for viser's handler only, under a
lock, restored at once. :meth:`Guard.require_installed` fails the App closed when viser did not go
through it (``tests/test_ui_security.py`` checks the hook and the names it relies on).
"""

from __future__ import annotations

import contextlib
import http
import ipaddress
import logging
import math
import socket
import threading
import time
from collections import Counter
from collections.abc import Awaitable, Callable, Iterable, Iterator
from dataclasses import dataclass
from inspect import isawaitable
from typing import Any, Protocol
from urllib.parse import urlsplit

import msgspec
import viser
import websockets.asyncio.server
from websockets.asyncio.server import ServerConnection
from websockets.datastructures import MultipleValuesError
from websockets.http11 import Request, Response

from qpctrl.checks import shorten

LOG = logging.getLogger("qpctrl.ui")
#: the module whose connection handler is guarded (viser's WebsockServer's)
VISER_INFRA = "viser.infra._infra"
#: longest name or uuid a client may send
MAX_NAME = 200
#: a camera's image side (px)
MAX_PIXELS = 100_000
#: an uploaded file (the Replay folder's trajectory.npz): at most this many bytes, sent by viser's
#: client in parts of UPLOAD_PART bytes, at most MAX_UPLOADS under way at once, each for at most
#: UPLOAD_SECONDS (qpctrl.ui.replay.MAX_UPLOAD_BYTES is the same cap)
MAX_UPLOAD = 32 * 1024 * 1024
UPLOAD_PART = 512 * 1024
MAX_UPLOADS = 2
UPLOAD_SECONDS = 120.0
#: the same refusal is logged at most once in this many seconds (a client may repeat it)
LOG_EVERY = 5.0

Report = Callable[[str], None]


class UnguardedServerError(RuntimeError):
    """viser did not start its websocket server through :func:`guarded_serve` (viser changed):
    the UI cannot check origins and inputs, so it does not serve."""


# -- origins ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Origin:
    """A web origin: scheme, host (lower case, an IPv6 address without brackets) and port."""

    scheme: str
    host: str
    port: int

    def __str__(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"{self.scheme}://{host}:{self.port}"


DEFAULT_PORTS = {"http": 80, "https": 443}


def parse_origin(text: str) -> Origin | None:
    """``scheme://host[:port]`` (http or https, no user, query or fragment; a lone ``/`` path is
    tolerated), or None."""
    try:
        u = urlsplit(text.strip())
        port = u.port
    except ValueError:
        return None
    scheme = u.scheme.lower()
    if (
        scheme not in DEFAULT_PORTS
        or not u.hostname
        or u.username is not None
        or u.password is not None
        or u.path not in ("", "/")
        or u.query
        or u.fragment
    ):
        return None
    return Origin(scheme, u.hostname.lower(), port if port is not None else DEFAULT_PORTS[scheme])


def parse_host(text: str) -> tuple[str, int] | None:
    """A ``Host`` header's (host, port): the port 80 when absent (the UI serves plain HTTP)."""
    if not text or any(c in text for c in "/@?#\\ "):
        return None
    try:
        u = urlsplit("//" + text)
        port = u.port
    except ValueError:
        return None
    if not u.hostname:
        return None
    return u.hostname.lower(), port if port is not None else 80


def allowed_origin(text: str, field: str = "--allow-origin") -> Origin:
    """An ``--allow-origin`` value as an :class:`Origin`; ValueError naming ``field`` otherwise."""
    origin = parse_origin(text) if isinstance(text, str) else None
    if origin is None:
        raise ValueError(
            f"{field}: expected an origin as a browser sends it, http(s)://HOST[:PORT] (no path), "
            f"got {shorten(text)}"
        )
    return origin


def _ip(host: str) -> ipaddress.IPv4Address | ipaddress.IPv6Address | None:
    try:
        return ipaddress.ip_address(host)
    except ValueError:
        return None


def is_loopback_name(host: str) -> bool:
    """``localhost`` (or a name under it, which browsers resolve to loopback), 127.0.0.0/8, ::1."""
    if host == "localhost" or host.endswith(".localhost"):
        return True
    ip = _ip(host)
    if isinstance(ip, ipaddress.IPv6Address) and ip.ipv4_mapped is not None:
        ip = ip.ipv4_mapped
    return ip is not None and ip.is_loopback


def loopback_bind(host: str) -> bool:
    """Every address ``host`` resolves to is a loopback one (the server serves this machine only)."""
    try:
        infos = socket.getaddrinfo(host, None, type=socket.SOCK_STREAM)
    except (OSError, UnicodeError, ValueError):
        return False
    return bool(infos) and all(is_loopback_name(str(info[4][0])) for info in infos)


class OriginPolicy:
    """Which ``Origin`` a websocket handshake may carry (see :meth:`refusal`)."""

    def __init__(self, bind_host: str, allowed: Iterable[Origin] = ()) -> None:
        self.bind_host = bind_host
        self.loopback = loopback_bind(bind_host)
        self.allowed = frozenset(allowed)
        name = socket.gethostname().lower()
        #: names of this machine a page may be loaded by (no one else's DNS can rebind them)
        self.own_names = frozenset(n for n in (name, name.split(".")[0]) if n)

    def _not_rebindable(self, host: str) -> bool:
        return _ip(host) is not None or is_loopback_name(host) or host in self.own_names

    def refusal(self, origin: str | None, host: str | None, port: int) -> str | None:
        """Why a handshake with these ``Origin`` and ``Host`` headers, to the server's ``port``, is
        refused (None: accepted). Accepted: no ``Origin`` (not a browser); an ``--allow-origin``
        one; else the page's own: http(s), the server's port, and its host the one the browser
        reached the server by (the ``Host`` header's, port included), that host an IP address,
        localhost or this machine's name (a DNS name could be rebound to this machine by a foreign
        page: give it with --allow-origin); on a loopback bind any loopback name
        (localhost, 127.0.0.1, [::1]) with the server's port is the page's own."""
        if origin is None:
            return None
        parsed = parse_origin(origin)
        if parsed is None:
            return f"Origin {shorten(origin)} is not an http(s) origin"
        if parsed in self.allowed:
            return None
        if parsed.port != port:
            return (
                f"Origin {shorten(origin)} is not this UI's page (served on port {port}; "
                "app.py --allow-origin ORIGIN accepts a proxy's)"
            )
        if self.loopback and is_loopback_name(parsed.host):
            return None
        reached = parse_host(host) if host is not None else None
        if reached != (parsed.host, parsed.port):
            return (
                f"Origin {shorten(origin)} is not this UI's page (the browser reached the UI as "
                f"Host {shorten(host)})"
            )
        if not self._not_rebindable(parsed.host):
            return (
                f"Origin {shorten(origin)}: {shorten(parsed.host)} is a DNS name, not this "
                f"machine's address (app.py --allow-origin {parsed} if it is your proxy's)"
            )
        return None


# -- client inputs ---------------------------------------------------------------------------------
class RefusedInputError(ValueError):
    """A client's message refused (its text says why)."""


class DraftInput(Exception):  # noqa: N818 (not an error: a draft, dropped silently)
    """A typed field's own value update (a draft: the field's record applies it,
    :mod:`qpctrl.ui.fields`): dropped without a refusal."""


class Channel(Protocol):
    """The typed fields' channel (:class:`qpctrl.ui.fields.Fields`), as the input filter asks it."""

    def screen(self, uuid: str, value: Any) -> str | None:
        """None: not one of its fields (checked as any input); "record": a checked record of its
        channel, for viser; "draft": a field's own update, dropped. RefusedInputError: a bad
        record."""
        ...


def _finite(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise RefusedInputError(f"{what}: expected a number, got {shorten(value)}")
    x = float(value)
    if not math.isfinite(x):
        raise RefusedInputError(f"{what}: expected a finite number, got {shorten(value)}")
    return x


def _vector(value: Any, n: int, what: str) -> list[float]:
    ok = isinstance(value, list | tuple) and len(value) == n
    ok = ok and all(not isinstance(x, bool) and isinstance(x, int | float) for x in value)
    if not ok or not all(math.isfinite(x) for x in value):
        raise RefusedInputError(f"{what}: expected {n} finite numbers, got {shorten(value)}")
    return [float(x) for x in value]


def unit_quaternion(value: Any, what: str = "wxyz") -> list[float]:
    """A quaternion (w, x, y, z) normalised: 4 finite numbers, not all zero; RefusedInputError otherwise."""
    expected = f"{what}: expected a quaternion (w, x, y, z), 4 finite numbers not all zero"
    if not isinstance(value, list | tuple) or len(value) != 4:
        raise RefusedInputError(f"{expected}, got {shorten(value)}")
    try:
        v = [_finite(x, what) for x in value]
    except RefusedInputError:
        raise RefusedInputError(f"{expected}, got {shorten(value)}") from None
    scale = max(abs(x) for x in v)  # (1e300s would overflow the norm: scaled first)
    if scale == 0.0:
        raise RefusedInputError(f"{expected}, got {shorten(value)}")
    v = [x / scale for x in v]
    norm = math.sqrt(sum(x * x for x in v))
    return [x / norm for x in v]


def _name(value: Any, what: str) -> str:
    if not isinstance(value, str) or len(value) > MAX_NAME:
        raise RefusedInputError(
            f"{what}: expected a name of at most {MAX_NAME} characters, got {shorten(value)}"
        )
    return value


#: the fields of each message this UI takes from a client, (required, optional), as viser's
#: dataclasses declare them (tests/test_ui_security.py compares)
FIELDS: dict[str, tuple[frozenset[str], frozenset[str]]] = {
    "ViewerCameraMessage": (
        frozenset(
            [
                "wxyz",
                "position",
                "fov",
                "near",
                "far",
                "image_height",
                "image_width",
                "look_at",
                "up_direction",
            ]
        ),
        frozenset(),
    ),
    "TransformControlsUpdateMessage": (
        frozenset({"name", "wxyz", "position"}),
        frozenset({"owner"}),
    ),
    "TransformControlsDragStartMessage": (frozenset({"name"}), frozenset({"owner"})),
    "TransformControlsDragEndMessage": (frozenset({"name"}), frozenset({"owner"})),
    "CommandTriggerMessage": (frozenset({"uuid"}), frozenset()),
    "GuiUpdateMessage": (frozenset({"uuid", "updates"}), frozenset()),
    # (the Replay folder's upload button: a trajectory.npz, size-capped, ClientInputs._upload_*)
    "FileTransferStartUpload": (
        frozenset(
            {
                "source_component_uuid",
                "transfer_uuid",
                "filename",
                "mime_type",
                "part_count",
                "size_bytes",
            }
        ),
        frozenset(),
    ),
    "FileTransferPart": (
        frozenset({"source_component_uuid", "transfer_uuid", "part_index", "content"}),
        frozenset(),
    ),
}


def _fields(m: dict[str, Any], kind: str) -> None:
    keys = set(m) - {"type"}
    need, may = FIELDS[kind]
    missing, unknown = sorted(need - keys), sorted(keys - need - may)
    if missing or unknown:
        parts = ([f"missing {', '.join(missing)}"] if missing else []) + (
            [f"unknown field {', '.join(shorten(k) for k in unknown)}"] if unknown else []
        )
        raise RefusedInputError(f"{kind}: {'; '.join(parts)}")


def _camera(m: dict[str, Any]) -> None:
    kind = "ViewerCameraMessage"
    _fields(m, kind)
    m["wxyz"] = unit_quaternion(m["wxyz"], f"{kind}.wxyz")
    for key in ("position", "look_at", "up_direction"):
        _vector(m[key], 3, f"{kind}.{key}")
    if not any(m["up_direction"]):
        raise RefusedInputError(
            f"{kind}.up_direction: expected a direction, got {shorten(m['up_direction'])}"
        )
    fov = _finite(m["fov"], f"{kind}.fov")
    if not 0.0 < fov < math.pi:
        raise RefusedInputError(
            f"{kind}.fov: expected an angle in (0, π) rad, got {shorten(m['fov'])}"
        )
    near, far = _finite(m["near"], f"{kind}.near"), _finite(m["far"], f"{kind}.far")
    if not 0.0 < near < far:
        raise RefusedInputError(f"{kind}.near, far: expected 0 < near < far, got {near:g}, {far:g}")
    for key in ("image_height", "image_width"):
        v = m[key]
        if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= MAX_PIXELS:
            raise RefusedInputError(
                f"{kind}.{key}: expected an integer in [0, {MAX_PIXELS}], got {shorten(v)}"
            )


def _gizmo(m: dict[str, Any]) -> None:
    kind = "TransformControlsUpdateMessage"
    _fields(m, kind)
    _name(m["name"], f"{kind}.name")
    _name(m.get("owner", ""), f"{kind}.owner")
    m["wxyz"] = unit_quaternion(m["wxyz"], f"gizmo {shorten(m['name'])}: wxyz")
    _vector(m["position"], 3, f"gizmo {shorten(m['name'])}: position")


def _named(kind: str) -> Callable[[dict[str, Any]], None]:
    def check(m: dict[str, Any]) -> None:
        _fields(m, kind)
        _name(m["name"], f"{kind}.name")
        _name(m.get("owner", ""), f"{kind}.owner")

    return check


def _command(m: dict[str, Any]) -> None:
    _fields(m, "CommandTriggerMessage")
    _name(m["uuid"], "CommandTriggerMessage.uuid")


def gui_value(handle: Any, value: Any, label: str | None = None) -> Any:
    """``value`` for the input ``handle`` as a client sent it, checked by the control's kind (the
    value viser then stores); RefusedInputError otherwise, its text starting with ``label``. The input
    filter checks a client's message with it, and the panel each value it acts on."""
    label = "value" if label is None else label
    if isinstance(handle, viser.GuiCheckboxHandle):
        if not isinstance(value, bool):
            raise RefusedInputError(f"{label}: expected true or false, got {shorten(value)}")
        return value
    if isinstance(handle, viser.GuiSliderHandle | viser.GuiNumberHandle):
        return _finite(value, label)
    if isinstance(handle, viser.GuiVector3Handle):
        return _vector(value, 3, label)
    if isinstance(handle, viser.GuiDropdownHandle | viser.GuiButtonGroupHandle):
        options = tuple(handle.options)
        if not isinstance(value, str) or value not in options:
            listed = ", ".join(repr(o) for o in options[:12]) + (", …" if len(options) > 12 else "")
            raise RefusedInputError(f"{label}: expected one of {listed}, got {shorten(value)}")
        return value
    if isinstance(handle, viser.GuiButtonHandle):
        if value is not True:
            raise RefusedInputError(f"{label}: a button's click is true, got {shorten(value)}")
        return value
    raise RefusedInputError(f"{label}: this UI takes no value from a {type(handle).__name__}")


_NOT_SENT = object()  #: no value sent (ClientInputs.latest)


class ClientInputs:
    """Checks every message a client sends (see the module docstring); :meth:`check` returns the
    message as checked (re-encoded, normalised values in it) for viser, or raises RefusedInputError."""

    def __init__(self) -> None:
        #: viser's GUI inputs by uuid (ViserServer.gui's own map; set by :meth:`attach`)
        self._inputs: dict[str, Any] = {}
        #: the typed fields' channel (set by the panel): its records and its fields' drafts
        self.channel: Channel | None = None
        self._checks: dict[str, Callable[[dict[str, Any]], None]] = {
            "ViewerCameraMessage": _camera,
            "TransformControlsUpdateMessage": _gizmo,
            "TransformControlsDragStartMessage": _named("TransformControlsDragStartMessage"),
            "TransformControlsDragEndMessage": _named("TransformControlsDragEndMessage"),
            "CommandTriggerMessage": _command,
            "GuiUpdateMessage": self._gui,
            "FileTransferStartUpload": self._upload_start,
            "FileTransferPart": self._upload_part,
        }
        #: the last value a client sent each control, as checked (uuid → value): what a control's
        #: callback acts on (:meth:`latest`), whatever a sync in another thread has put in the
        #: control since
        self._sent: dict[str, Any] = {}
        #: the uploads under way: transfer uuid → (expiry, parts announced, parts received)
        self._uploads: dict[str, tuple[float, int, set[int]]] = {}
        self._uploads_lock = threading.Lock()

    def attach(self, server: viser.ViserServer) -> None:
        inputs = getattr(server.gui, "_gui_input_handle_from_uuid", None)
        if not isinstance(inputs, dict):
            raise UnguardedServerError(
                "viser's GUI keeps no map of its inputs (ViserServer.gui._gui_input_handle_from_uuid):"
                " the UI cannot check the values clients send, so it does not serve"
            )
        self._inputs = inputs

    def _gui(self, m: dict[str, Any]) -> None:
        kind = "GuiUpdateMessage"
        _fields(m, kind)
        uuid = _name(m["uuid"], f"{kind}.uuid")
        updates = m["updates"]
        if not isinstance(updates, dict) or set(updates) != {"value"}:
            raise RefusedInputError(
                f"{kind}: a client changes a control's value only, got {shorten(updates)}"
            )
        verdict = None if self.channel is None else self.channel.screen(uuid, updates["value"])
        if verdict == "record":
            return
        handle = self._inputs.get(uuid)
        if handle is None:
            raise RefusedInputError(f"{kind}: no control {shorten(uuid)}")
        label = str(getattr(handle, "label", uuid))
        updates["value"] = gui_value(handle, updates["value"], label)
        if verdict == "draft":  # (checked as any value first: a malformed one is refused)
            raise DraftInput(uuid)
        self._sent[uuid] = updates["value"]
        if len(self._sent) > 2 * len(self._inputs) + 100:  # (controls removed since: forgotten)
            for gone in [k for k in self._sent if k not in self._inputs]:
                del self._sent[gone]

    def latest(self, handle: Any) -> Any:
        """The value a client last sent ``handle`` (as viser stores it: its type), or the control's
        value if none came. viser sets a control's value on its event loop and calls the control's
        callbacks later, in its thread pool, where they read the control: in between, a sync in
        another thread (the loop's, or the previous input's own) may have shown the value in force
        there again. Seen under load: a Ghost box ticked and at once unticked, the second tick
        overwritten by the first's sync and the ghost left on."""
        uuid = str(getattr(getattr(handle, "_impl", None), "uuid", ""))
        value = self._sent.get(uuid, _NOT_SENT)  # (one read: the event loop may prune meanwhile)
        if value is _NOT_SENT:
            return handle.value
        current = handle.value
        if isinstance(current, tuple):
            return tuple(type(current[0])(v) for v in value) if current else tuple(value)
        return type(current)(value) if isinstance(current, int | float) else value

    def _upload_start(self, m: dict[str, Any]) -> None:
        """An upload's announcement: to an upload button of the panel, at most MAX_UPLOAD bytes
        in viser's parts, at most MAX_UPLOADS under way."""
        kind = "FileTransferStartUpload"
        _fields(m, kind)
        uuid = _name(m["source_component_uuid"], f"{kind}.source_component_uuid")
        if not isinstance(self._inputs.get(uuid), viser.GuiUploadButtonHandle):
            raise RefusedInputError(f"{kind}: no upload button {shorten(uuid)}")
        transfer = _name(m["transfer_uuid"], f"{kind}.transfer_uuid")
        _name(m["filename"], f"{kind}.filename")
        _name(m["mime_type"], f"{kind}.mime_type")
        size, parts = m["size_bytes"], m["part_count"]
        if isinstance(size, bool) or not isinstance(size, int) or not 0 <= size <= MAX_UPLOAD:
            raise RefusedInputError(
                f"upload: a file of at most {MAX_UPLOAD // 2**20} MiB, got {shorten(size)} bytes"
            )
        if isinstance(parts, bool) or parts != -(-size // UPLOAD_PART):
            raise RefusedInputError(
                f"{kind}.part_count: expected {-(-size // UPLOAD_PART)} parts of at most "
                f"{UPLOAD_PART} bytes for {size} bytes, got {shorten(parts)}"
            )
        now = time.monotonic()
        with self._uploads_lock:
            for key in [k for k, v in self._uploads.items() if v[0] < now]:
                del self._uploads[key]
            if transfer in self._uploads or len(self._uploads) >= MAX_UPLOADS:
                raise RefusedInputError(
                    f"upload: {len(self._uploads)} under way already (at most {MAX_UPLOADS})"
                )
            if parts:
                self._uploads[transfer] = (now + UPLOAD_SECONDS, parts, set())

    def _upload_part(self, m: dict[str, Any]) -> None:
        """A part of an upload announced (its index new and in range, at most UPLOAD_PART
        bytes)."""
        kind = "FileTransferPart"
        _fields(m, kind)
        if m["source_component_uuid"] is not None:
            _name(m["source_component_uuid"], f"{kind}.source_component_uuid")
        transfer = _name(m["transfer_uuid"], f"{kind}.transfer_uuid")
        index, content = m["part_index"], m["content"]
        if not isinstance(content, bytes) or len(content) > UPLOAD_PART:
            got = f"{len(content)}" if isinstance(content, bytes) else f"a {type(content).__name__}"
            raise RefusedInputError(
                f"{kind}.content: expected at most {UPLOAD_PART} bytes, got {got}"
            )
        with self._uploads_lock:
            state = self._uploads.get(transfer)
            if state is None:
                raise RefusedInputError(f"{kind}: no upload {shorten(transfer)} under way")
            _, parts, seen = state
            if isinstance(index, bool) or not isinstance(index, int) or not 0 <= index < parts:
                raise RefusedInputError(
                    f"{kind}.part_index: expected 0 to {parts - 1}, got {shorten(index)}"
                )
            if index in seen:
                raise RefusedInputError(f"{kind}.part_index: part {index} sent already")
            seen.add(index)
            if len(seen) == parts:
                del self._uploads[transfer]

    def check(self, raw: Any) -> Any:
        if not isinstance(raw, bytes):
            raise RefusedInputError(
                f"a {type(raw).__name__} frame; expected viser's binary messages"
            )
        try:
            m = msgspec.msgpack.decode(raw)
        except (msgspec.DecodeError, ValueError, TypeError) as exc:
            raise RefusedInputError(f"not a message ({exc})") from None
        if not isinstance(m, dict) or not isinstance(m.get("type"), str):
            raise RefusedInputError(f"not a message (no type): {shorten(m)}")
        kind = m["type"]
        check = self._checks.get(kind)
        if check is None:
            raise RefusedInputError(
                f"{shorten_kind(kind)}: not a message this UI takes from a client (it takes "
                f"{', '.join(self._checks)})"
            )
        check(m)
        return msgspec.msgpack.encode(m)  # (what was checked, normalised: all viser reads)


def shorten_kind(kind: str) -> str:
    return kind if len(kind) <= 60 and kind.isidentifier() else shorten(kind)


# -- the guard: both, installed into viser's server ------------------------------------------------
class Guard:
    """The origin check and the input filter of one App's server; counts what it refused and
    reports each refusal through ``report`` (the App's messages) and the log."""

    def __init__(self, policy: OriginPolicy, report: Report | None = None) -> None:
        self.policy = policy
        self.inputs = ClientInputs()
        self.report = report
        self.installed = 0  #: viser's serve calls that went through the hook
        self.refused: Counter[str] = Counter()  #: "origin", "input"
        #: "origin", "input", "draft" (a typed field's own update, dropped)
        self.accepted: Counter[str] = Counter()
        self._logged: dict[str, float] = {}
        self._lock = threading.Lock()

    def _refuse(self, kind: str, text: str) -> None:
        """Log (the same text once in LOG_EVERY s) and report a refusal, then count it (so that a
        count seen includes its report)."""
        now = time.monotonic()
        with self._lock:
            last = self._logged.get(text)
            log = last is None or now - last >= LOG_EVERY
            if log:
                if len(self._logged) > 1000:
                    self._logged.clear()
                self._logged[text] = now
        if log:
            LOG.warning(text)
        if self.report is not None:
            try:
                self.report(text)
            except Exception as exc:  # (a message board: it must not stop the check)
                LOG.error(f"reporting a refusal: {exc!r}")
        with self._lock:
            self.refused[kind] += 1

    def require_installed(self) -> None:
        if not self.installed:
            raise UnguardedServerError(
                f"viser {viser.__version__} did not start its websocket server through "
                "websockets.asyncio.server.serve: the UI cannot check origins and inputs there, "
                "so it does not serve (qpctrl/ui/guard.py)"
            )

    def process_request(
        self, inner: Callable[[ServerConnection, Request], Any] | None
    ) -> Callable[[ServerConnection, Request], Awaitable[Response | None]]:
        """viser's ``process_request`` (its static files), then, for a request it leaves to the
        websocket handshake, the origin check: 403 unless accepted."""

        async def check(connection: ServerConnection, request: Request) -> Response | None:
            if inner is not None:
                response = inner(connection, request)
                if isawaitable(response):
                    response = await response
                if response is not None:
                    return response  # an HTTP request (viser's files): no websocket
            try:
                origin, host = request.headers.get("Origin"), request.headers.get("Host")
            except MultipleValuesError:
                why: str | None = "several Origin or Host headers"
            else:
                why = self.policy.refusal(origin, host, int(connection.local_address[1]))
            if why is None:
                with self._lock:
                    self.accepted["origin"] += 1
                return None
            self._refuse("origin", f"refused a websocket connection: {why}")
            return connection.respond(http.HTTPStatus.FORBIDDEN, f"qpctrl UI: {why}\n")

        return check

    def handler(
        self, inner: Callable[[ServerConnection], Awaitable[None]]
    ) -> Callable[[ServerConnection], Awaitable[None]]:
        """viser's connection handler with the connection's ``recv`` filtered: a refused message is
        dropped (reported), the next one read."""

        async def guarded(connection: ServerConnection) -> None:
            recv = connection.recv

            async def filtered(*args: Any, **kwargs: Any) -> Any:
                while True:
                    raw = await recv(*args, **kwargs)
                    try:
                        out = self.inputs.check(raw)
                    except DraftInput:  # a typed field's draft: not the session's, not refused
                        with self._lock:
                            self.accepted["draft"] += 1
                        continue
                    except RefusedInputError as exc:
                        self._refuse("input", f"refused a client's input: {exc}")
                        continue
                    except Exception as exc:  # a bug here fails closed, in one line
                        self._refuse(
                            "input", f"refused a client's input: it could not be checked ({exc!r})"
                        )
                        continue
                    with self._lock:
                        self.accepted["input"] += 1
                    return out

            connection.recv = filtered  # type: ignore[method-assign]
            await inner(connection)

        return guarded


_ACTIVE: Guard | None = None
_SERVE_LOCK = threading.Lock()


class _GuardedServe(websockets.asyncio.server.serve):
    """``websockets.asyncio.server.serve`` with the active guard around viser's handler."""

    def __init__(
        self, handler: Any, *args: Any, process_request: Any = None, **kwargs: Any
    ) -> None:
        guard = _ACTIVE
        if guard is not None and getattr(handler, "__module__", None) == VISER_INFRA:
            handler = guard.handler(handler)
            process_request = guard.process_request(process_request)
            guard.installed += 1
        super().__init__(handler, *args, process_request=process_request, **kwargs)


@contextlib.contextmanager
def guarded_serve(guard: Guard) -> Iterator[Guard]:
    """Within: a ViserServer started here serves through ``guard`` (see the module docstring)."""
    global _ACTIVE
    module = websockets.asyncio.server
    with _SERVE_LOCK:
        original = module.serve
        module.serve = _GuardedServe  # type: ignore[misc]
        _ACTIVE = guard
        try:
            yield guard
        finally:
            module.serve = original  # type: ignore[misc]
            _ACTIVE = None
