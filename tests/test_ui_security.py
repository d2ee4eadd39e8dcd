"""The UI's security model (docs/reliability.md, "The UI's security model"), tried as an attacker
would, with raw websocket clients on an App no browser looks at: a foreign Origin refused at the
handshake; the Scenario dropdown naming an entry of the server's list, never a path; every
malformed value a client can send refused before viser stores it (never re-sent to a new client)
and before the session sees it; the names in viser the guard relies on; a URDF's mesh that
cannot be found named in the messages and the log."""

from __future__ import annotations

import base64
import contextlib
import dataclasses
import inspect
import logging
import math
import os
import re
import socket
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import pytest
import viser
import viser._messages
import viser.infra._infra
import websockets.asyncio.server
import zstandard
from websockets.sync.client import ClientConnection, connect
from websockets.typing import Origin, Subprotocol

from qpctrl.models import resolve_path
from qpctrl.scenarios import spec as scenario_spec
from qpctrl.ui import App
from qpctrl.ui import guard as ui_guard
from qpctrl.ui.guard import (
    FIELDS,
    OriginPolicy,
    RefusedInputError,
    UnguardedServerError,
    allowed_origin,
    gui_value,
    unit_quaternion,
)
from qpctrl.ui.scene import urdf_with_meshes

ROOT = Path(__file__).resolve().parents[1]
PROTOCOL = f"viser-v{viser.__version__}"
PROXY = "https://robot.example.org"  #: the module App's --allow-origin
TIMEOUT = 60.0  #: s: a condition's wait (a loaded 2-core machine)
CAMERA = {"type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0], "position": [1.0, 1.0, 1.0],
          "fov": 1.0, "near": 0.01, "far": 100.0, "image_height": 800, "image_width": 1280,
          "look_at": [0.0, 0.0, 0.0], "up_direction": [0.0, 0.0, 1.0]}  # fmt: skip


def wait_until(condition: Callable[[], bool], what: str, timeout: float = TIMEOUT) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.005)


def _scenario_copy(folder: Path, name: str) -> Path:
    text = (ROOT / "scenarios" / "point_to_point.toml").read_text()
    path = folder / f"{name}.toml"
    path.write_text(re.sub(r'^name = ".*"$', f'name = "{name}"', text, count=1, flags=re.M))
    return path


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A scenario file the App offers (named on its command line) and one it does not (a valid
    TOML anywhere on disk: what a client must never make it read)."""
    folder = tmp_path_factory.mktemp("scenarios")
    return {"offered": _scenario_copy(folder, "offered_copy"),
            "outside": _scenario_copy(folder, "outside_copy")}  # fmt: skip


@pytest.fixture(scope="module")
def app(files: dict[str, Path]) -> Iterator[App]:
    application = App(port=0, offer=[str(files["offered"])], allow_origins=[PROXY])
    try:
        if application.session.playing:
            application.toggle_play()  # paused: nothing moves but what a client does
        yield application
    finally:
        application.close()


@pytest.fixture
def loads(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    """Every scenario file read while the test runs (the loader's and the finder's arguments)."""
    seen: list[str] = []
    load, find = scenario_spec.load, scenario_spec.find

    def spy_load(name: Any, sets: Any = None) -> Any:
        seen.append(str(name))
        return load(name, sets)

    def spy_find(name: Any) -> Any:
        seen.append(str(name))
        return find(name)

    monkeypatch.setattr(scenario_spec, "load", spy_load)
    monkeypatch.setattr(scenario_spec, "find", spy_find)
    return seen


# -- origins: the handshake --------------------------------------------------------------------------
def _handshake(port: int, headers: list[tuple[str, str]]) -> tuple[int, bytes]:
    """A websocket handshake with exactly these headers (besides the upgrade's own): the
    response's status and bytes."""
    key = base64.b64encode(os.urandom(16)).decode()
    lines = ["GET / HTTP/1.1", *(f"{k}: {v}" for k, v in headers), "Upgrade: websocket",
             "Connection: Upgrade", f"Sec-WebSocket-Key: {key}", "Sec-WebSocket-Version: 13",
             f"Sec-WebSocket-Protocol: {PROTOCOL}", "", ""]  # fmt: skip
    with socket.create_connection(("127.0.0.1", port), timeout=TIMEOUT) as s:
        s.sendall("\r\n".join(lines).encode())
        data = b""
        while b"\r\n\r\n" not in data:
            chunk = s.recv(65536)
            if not chunk:
                break
            data += chunk
    return int(data.split(b" ", 2)[1]), data


FOREIGN = [
    ("a foreign page", "http://evil.example", "{own}"),
    ("a foreign https page", "https://evil.example", "{own}"),
    ("DNS rebinding", "http://evil.example:{port}", "evil.example:{port}"),
    ("rebinding, https", "https://evil.example:{port}", "evil.example:{port}"),
    ("another port of this machine", "http://127.0.0.1:{other}", "{own}"),
    ("another machine's page", "http://192.0.2.7:{port}", "{own}"),
    ("a sandboxed page", "null", "{own}"),
    ("a file", "file://", "{own}"),
    ("an extension", "chrome-extension://abcdefgh", "{own}"),
    ("a websocket scheme", "ws://127.0.0.1:{port}", "{own}"),
    ("a path", "http://127.0.0.1:{port}/x", "{own}"),
    ("a user", "http://u@127.0.0.1:{port}", "{own}"),
    ("a bad port", "http://127.0.0.1:99999", "{own}"),
    ("empty", "", "{own}"),
    ("a near miss of the proxy", "https://robot.example.org.evil.example", "{own}"),
    ("the proxy over http", "http://robot.example.org", "{own}"),
]  # fmt: skip
OWN = [
    ("no Origin (not a browser)", None, "{own}"),
    ("the page", "http://127.0.0.1:{port}", "{own}"),
    ("localhost", "http://localhost:{port}", "localhost:{port}"),
    ("localhost to 127.0.0.1", "http://localhost:{port}", "{own}"),
    ("[::1]", "http://[::1]:{port}", "{own}"),
    ("upper case", "HTTP://LOCALHOST:{port}", "{own}"),
    ("the --allow-origin", PROXY, "robot.example.org"),
    ("the --allow-origin, its port written", PROXY + ":443", "robot.example.org"),
]  # fmt: skip


def _fill(text: str | None, app: App) -> str | None:
    if text is None:
        return None
    return text.format(own=f"127.0.0.1:{app.port}", port=app.port, other=app.port + 1)


@pytest.mark.parametrize(("case", "origin", "host"), FOREIGN, ids=[c[0] for c in FOREIGN])
def test_a_foreign_origin_is_refused_at_the_handshake(
    app: App, caplog: pytest.LogCaptureFixture, case: str, origin: str, host: str
) -> None:
    """403 before viser sees the connection (no client, nothing sent but the refusal), named in
    the UI's messages and in the log."""
    clients, accepted = len(app.server.get_clients()), app.guard.accepted["origin"]
    refused = app.guard.refused["origin"]
    headers = [("Host", str(_fill(host, app))), ("Origin", str(_fill(origin, app)))]
    with caplog.at_level(logging.WARNING, logger="qpctrl.ui"):
        status, data = _handshake(app.port, headers)
    assert status == 403, data
    assert app.guard.refused["origin"] == refused + 1
    assert app.guard.accepted["origin"] == accepted
    assert len(app.server.get_clients()) == clients
    assert b"qpctrl UI: " in data and b"viser" not in data.lower().split(b"\r\n\r\n", 1)[1]
    texts = app.session.messages.texts()
    assert any(t.startswith("refused a websocket connection: ") for t in texts), texts
    logged = [r.getMessage() for r in caplog.records if r.name == "qpctrl.ui"]
    assert any(m.startswith("refused a websocket connection: ") for m in logged), logged


def test_several_origin_headers_are_refused(app: App) -> None:
    own = f"http://127.0.0.1:{app.port}"
    headers = [
        ("Host", f"127.0.0.1:{app.port}"),
        ("Origin", own),
        ("Origin", "http://evil.example"),
    ]
    assert _handshake(app.port, headers)[0] == 403


@pytest.mark.parametrize(("case", "origin", "host"), OWN, ids=[c[0] for c in OWN])
def test_the_ui_s_own_page_and_programs_are_accepted(
    app: App, case: str, origin: str | None, host: str
) -> None:
    headers = [("Host", str(_fill(host, app)))]
    if origin is not None:
        headers.append(("Origin", str(_fill(origin, app))))
    accepted = app.guard.accepted["origin"]
    status, data = _handshake(app.port, headers)
    assert status == 101, data
    assert app.guard.accepted["origin"] == accepted + 1


def test_the_origin_rule() -> None:
    """OriginPolicy, on a loopback bind and on every interface (0.0.0.0): the page's own origin
    is its Host (port included) when that is an address or this machine's name, never another
    DNS name (rebindable); a loopback bind's loopback names are one another's."""
    loop = OriginPolicy("127.0.0.1", [allowed_origin("https://ui.example.org:8443")])
    assert loop.loopback
    assert loop.refusal(None, None, 8080) is None
    assert loop.refusal("http://localhost:8080", "127.0.0.1:8080", 8080) is None
    assert loop.refusal("http://127.0.0.2:8080", "localhost:8080", 8080) is None
    assert loop.refusal("http://[::ffff:127.0.0.1]:8080", "x", 8080) is None
    assert loop.refusal("https://ui.example.org:8443", "ui.example.org:8443", 8080) is None
    assert loop.refusal("https://ui.example.org", "ui.example.org", 8080) is not None  # :443
    assert "port 8080" in str(loop.refusal("http://localhost:8081", "localhost:8081", 8080))
    everywhere = OriginPolicy("0.0.0.0")
    assert not everywhere.loopback
    assert everywhere.refusal("http://192.0.2.5:8080", "192.0.2.5:8080", 8080) is None
    assert everywhere.refusal("http://[2001:db8::1]:8080", "[2001:db8::1]:8080", 8080) is None
    assert everywhere.refusal("http://localhost:8080", "localhost:8080", 8080) is None
    name = socket.gethostname().lower()
    assert everywhere.refusal(f"http://{name}:8080", f"{name}:8080", 8080) is None
    rebound = everywhere.refusal("http://evil.example:8080", "evil.example:8080", 8080)
    assert "DNS name" in str(rebound) and "--allow-origin http://evil.example:8080" in str(rebound)
    other = everywhere.refusal("http://192.0.2.9:8080", "192.0.2.5:8080", 8080)
    assert "reached the UI as Host '192.0.2.5:8080'" in str(other)
    assert everywhere.refusal("http://localhost:8080", "192.0.2.5:8080", 8080) is not None
    assert everywhere.refusal("http://192.0.2.5:8080", None, 8080) is not None


@pytest.mark.parametrize(
    "text",
    [
        "evil.example",
        "*",
        "http://x.org/path",
        "ftp://x.org",
        "http://x.org:99999",
        "http://u:p@x.org",
        "null",
        "",
        "http://x.org?q",
    ],
)
def test_a_bad_allow_origin_is_named(text: str) -> None:
    with pytest.raises(ValueError, match=r"^--allow-origin: expected an origin as a browser"):
        allowed_origin(text)


# -- the guard in viser ------------------------------------------------------------------------------
def test_the_guard_is_in_viser_s_server_and_the_hook_gone(app: App) -> None:
    assert app.guard.installed >= 1
    assert websockets.asyncio.server.serve is not ui_guard._GuardedServe
    assert ui_guard._ACTIVE is None


def test_the_names_in_viser_the_guard_relies_on(app: App) -> None:
    """If viser changes these, the guard may no longer sit where it must: this fails first (and
    the App refuses to serve, next test)."""
    assert viser.infra._infra.__name__ == ui_guard.VISER_INFRA
    worker = inspect.getsource(viser.infra.WebsockServer._background_worker)
    assert "websockets.asyncio.server.serve(" in worker and "process_request=" in worker
    consumer = inspect.getsource(viser.infra._infra._message_consumer)
    assert "await websocket.recv()" in consumer and "deserialize(raw)" in consumer
    assert isinstance(app.server.gui._gui_input_handle_from_uuid, dict)
    for kind, (required, optional) in FIELDS.items():
        cls = getattr(viser._messages, kind)
        fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
        declared_optional = {n for n, f in fields.items() if f.default is not dataclasses.MISSING}
        assert set(fields) == required | optional, kind
        assert declared_optional == set(optional), kind


def test_the_app_refuses_to_serve_when_viser_bypasses_the_guard(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(ui_guard, "VISER_INFRA", "not.viser")
    with pytest.raises(UnguardedServerError, match="did not start its websocket server through"):
        App(port=0)
    assert websockets.asyncio.server.serve is not ui_guard._GuardedServe


# -- clients: raw websockets ------------------------------------------------------------------------
def _send(ws: ClientConnection, message: dict[str, Any] | bytes | str) -> None:
    ws.send(message if isinstance(message, bytes | str) else msgspec.msgpack.encode(message))


def _connect(app: App) -> ClientConnection:
    """A websocket of the UI's own page (its close waits 1 s, not websockets' default 10 s, for
    the server's closing frame: viser did not send one, which cost the module's teardown 10 s).
    Its queue of messages received is unbounded (``max_queue=None``): the tests send and rarely
    read, and with websockets' default of 16 the full queue stopped the connection reading, so
    the server's answers to its keepalive pings went unread and it closed itself (1011, seen in
    CI: a Load click then never reached the server)."""
    return connect(f"ws://127.0.0.1:{app.port}", origin=Origin(f"http://127.0.0.1:{app.port}"),
                   subprotocols=[Subprotocol(PROTOCOL)], open_timeout=TIMEOUT, max_size=None,
                   max_queue=None, close_timeout=1.0)  # fmt: skip


@contextlib.contextmanager
def _client(app: App) -> Iterator[ClientConnection]:
    """A client of the UI's own page, counted as connected by viser (its camera sent)."""
    before = set(app.server.get_clients())
    ws = _connect(app)
    with ws:
        _send(ws, CAMERA)
        wait_until(lambda: set(app.server.get_clients()) - before != set(), "viser's client")
        yield ws


@pytest.fixture(scope="module")
def client(app: App) -> Iterator[ClientConnection]:
    with _client(app) as ws:
        yield ws


def _uuid(handle: Any) -> str:
    return str(handle._impl.uuid)


def _gui(handle: Any, value: Any) -> dict[str, Any]:
    return {"type": "GuiUpdateMessage", "uuid": _uuid(handle), "updates": {"value": value}}


def _gizmo(wxyz: Any = (1.0, 0.0, 0.0, 0.0), position: Any = (0.0, 0.0, 0.3)) -> dict[str, Any]:
    return {"type": "TransformControlsUpdateMessage", "name": "/target", "wxyz": wxyz,
            "position": position, "owner": ""}  # fmt: skip


def _state(app: App) -> tuple[Any, ...]:
    """What a client's input could change: the session, the gizmo viser keeps, the panel's values."""
    s, p, g = app.session, app.panel, app.scene.target_gizmo
    goal = None if s.goal is None else tuple(np.round(s.goal.translation, 12))
    return (s.world.base.name, s.world.mode, s.world.settings, goal, s.following, s.recording,
            s.ghost_on, s.playing, tuple(g.position), tuple(g.wxyz), tuple(p.scenario.options),
            *(h.value for h in (p.record, p.weight, p.gain, p.lm, p.target, p.mode, p.solver,
                                p.scenario, p.ghost, p.limits, p.dynamics, p.plot_choice)),
            p.scenario.label, p.weight.visible)  # fmt: skip


def _refused(app: App, ws: ClientConnection, message: Any) -> str:
    """Send ``message``; it is refused (counted, named), nothing changed: the refusal's text."""
    before, count = _state(app), app.guard.refused["input"]
    _send(ws, message)
    wait_until(lambda: app.guard.refused["input"] > count, "the refusal")
    assert app.guard.refused["input"] == count + 1
    assert _state(app) == before
    texts = [t for t in app.session.messages.texts() if t.startswith("refused a client's input: ")]
    assert texts, app.session.messages.texts()
    return texts[0]


NAN, INF = math.nan, math.inf
BAD_QUATERNIONS = [
    ("zero", [0.0, 0.0, 0.0, 0.0]), ("zero ints", [0, 0, 0, 0]), ("NaN", [NAN, 0.0, 0.0, 0.0]),
    ("all NaN", [NAN] * 4), ("inf", [INF, 0.0, 0.0, 0.0]), ("-inf", [1.0, -INF, 0.0, 0.0]),
    ("short", [1.0, 0.0, 0.0]), ("long", [1.0, 0.0, 0.0, 0.0, 0.0]), ("empty", []),
    ("strings", ["1", "0", "0", "0"]), ("null", None), ("text", "1,0,0,0"), ("a number", 1.0),
    ("a map", {"w": 1.0}), ("nested", [[1.0], [0.0], [0.0], [0.0]]), ("booleans", [True, False, False, False]),
    ("null inside", [1.0, None, 0.0, 0.0]),
]  # fmt: skip
BAD_POSITIONS = [
    ("NaN", [NAN, 0.0, 0.3]), ("inf", [0.0, INF, 0.3]), ("-inf", [0.0, 0.0, -INF]),
    ("short", [0.0, 0.3]), ("long", [0.0, 0.0, 0.3, 1.0]), ("null", None), ("text", "0 0 0.3"),
    ("strings", ["0", "0", "0.3"]), ("a map", {"x": 0.0}),
]  # fmt: skip


BAD_GIZMOS = [(f"wxyz {c}", {"wxyz": v}, "wxyz: expected a quaternion (w, x, y, z)")
              for c, v in BAD_QUATERNIONS] + [
    (f"position {c}", {"position": v}, "position: expected 3 finite numbers")
    for c, v in BAD_POSITIONS
]  # fmt: skip


@pytest.mark.parametrize(("case", "field", "expected"), BAD_GIZMOS, ids=[c[0] for c in BAD_GIZMOS])
def test_a_malformed_gizmo_pose_is_refused(
    app: App, client: ClientConnection, case: str, field: dict[str, Any], expected: str
) -> None:
    text = _refused(app, client, _gizmo(**field))
    assert f"gizmo '/target': {expected}" in text, text


def _bad_gui(app: App) -> list[tuple[str, dict[str, Any], str]]:
    """(case, message, what the refusal says) for the panel's controls."""
    p = app.panel
    return [
        ("checkbox: a string", _gui(p.record, "false"), "expected true or false"),
        ("checkbox: a number", _gui(p.ghost, 1), "expected true or false"),
        ("checkbox: null", _gui(p.limits, None), "expected true or false"),
        ("checkbox: a list", _gui(p.record, [True]), "expected true or false"),
        ("slider: NaN", _gui(p.weight, NAN), "expected a finite number"),
        ("slider: inf", _gui(p.gain, INF), "expected a finite number"),
        ("slider: a string", _gui(p.weight, "1e308"), "expected a number"),
        ("slider: a boolean", _gui(p.lm, True), "expected a number"),
        ("slider: null", _gui(p.weight, None), "expected a number"),
        ("slider: a list", _gui(p.weight, [1.0]), "expected a number"),
        ("vector: short", _gui(p.target, [0.0, 0.3]), "expected 3 finite numbers"),
        ("vector: long", _gui(p.target, [0.0, 0.0, 0.3, 1.0]), "expected 3 finite numbers"),
        ("vector: NaN", _gui(p.target, [NAN, 0.0, 0.3]), "expected 3 finite numbers"),
        ("vector: inf", _gui(p.normal, [0.0, 0.0, INF]), "expected 3 finite numbers"),
        ("vector: strings", _gui(p.target, ["a", "b", "c"]), "expected 3 finite numbers"),
        ("vector: a number", _gui(p.target, 5), "expected 3 finite numbers"),
        ("vector: null", _gui(p.plane_point, None), "expected 3 finite numbers"),
        ("dropdown: a path", _gui(p.scenario, "/etc/passwd"), "expected one of"),
        ("dropdown: a relative path", _gui(p.scenario, "../../etc/x.toml"), "expected one of"),
        ("dropdown: a file outside the list", _gui(p.scenario, "OUTSIDE"), "expected one of"),
        ("dropdown: a near name", _gui(p.scenario, "point_to_point.toml"), "expected one of"),
        ("dropdown: a number", _gui(p.scenario, 3), "expected one of"),
        ("dropdown: a list", _gui(p.scenario, ["point_to_point"]), "expected one of"),
        ("dropdown: null", _gui(p.mode, None), "expected one of"),
        ("dropdown: not a mode", _gui(p.mode, "fly"), "expected one of"),
        ("dropdown: not a solver", _gui(p.solver, "rm -rf /"), "expected one of"),
        ("dropdown: not a law", _gui(p.dynamics, "free fall"), "expected one of"),
        ("dropdown: not a plant", _gui(p.plant, "bullet"), "expected one of"),
        ("dropdown: not a plot", _gui(p.plot_choice, "x" * 5000), "expected one of"),
        ("button group: not an option", _gui(p.load, "Load /etc/passwd"), "expected one of"),
        ("button group: a number", _gui(p.run, 0), "expected one of"),
        (
            "options rewritten",
            {
                "type": "GuiUpdateMessage",
                "uuid": _uuid(p.scenario),
                "updates": {"options": ["/etc/passwd"]},
            },
            "value only",
        ),
        (
            "value and options",
            {
                "type": "GuiUpdateMessage",
                "uuid": _uuid(p.scenario),
                "updates": {"value": "point_to_point", "options": ["x"]},
            },
            "value only",
        ),
        (
            "a label",
            {"type": "GuiUpdateMessage", "uuid": _uuid(p.scenario), "updates": {"label": "Pwned"}},
            "value only",
        ),
        (
            "hidden",
            {"type": "GuiUpdateMessage", "uuid": _uuid(p.weight), "updates": {"visible": False}},
            "value only",
        ),
        (
            "no updates",
            {"type": "GuiUpdateMessage", "uuid": _uuid(p.weight), "updates": {}},
            "value only",
        ),
        (
            "updates a list",
            {"type": "GuiUpdateMessage", "uuid": _uuid(p.weight), "updates": [1]},
            "value only",
        ),
        (
            "an unknown control",
            {"type": "GuiUpdateMessage", "uuid": "no-such-uuid", "updates": {"value": 1.0}},
            "no control",
        ),
        (
            "a uuid not a string",
            {"type": "GuiUpdateMessage", "uuid": [1], "updates": {"value": 1.0}},
            "uuid: expected a name",
        ),
        ("a markdown", _gui(p.readouts, "x"), "no control"),
    ]


def _bad_messages() -> list[tuple[str, Any, str]]:
    good = dict(CAMERA)
    return [
        ("a text frame", "hello", "a str frame"),
        ("not msgpack", b"\xc1\xff\x00", "not a message"),
        ("a msgpack list", msgspec.msgpack.encode([1, 2, 3]), "no type"),
        ("no type", msgspec.msgpack.encode({"name": "/target"}), "no type"),
        ("a type not a string", msgspec.msgpack.encode({"type": 5}), "no type"),
        ("an unknown type", {"type": "DropTablesMessage"}, "not a message this UI takes"),
        (
            "a server's message",
            {"type": "GuiRemoveMessage", "uuid": "x"},
            "not a message this UI takes",
        ),
        ("a share URL", {"type": "ShareUrlRequest"}, "not a message this UI takes"),
        ("a share URL's end", {"type": "ShareUrlDisconnect"}, "not a message this UI takes"),
        (
            "an upload",
            {
                "type": "FileTransferStartUpload",
                "source_component_uuid": "x",
                "transfer_uuid": "t",
                "filename": "/etc/passwd",
                "mime_type": "x",
                "part_count": 1,
                "size_bytes": 10**9,
            },
            "no upload button",  # (the Replay folder's upload: tests/test_ui_replay.py)
        ),
        ("a form", {"type": "GuiFormSubmitMessage", "uuid": "x"}, "not a message this UI takes"),
        (
            "a click",
            {"type": "SceneNodeClickMessage", "name": "/target"},
            "not a message this UI takes",
        ),
        (
            "a gizmo without its name",
            {"type": "TransformControlsUpdateMessage", "wxyz": [1, 0, 0, 0], "position": [0, 0, 0]},
            "missing name",
        ),
        ("a gizmo with a field more", {**_gizmo(), "scale": 1e9}, "unknown field 'scale'"),
        ("a gizmo named by a list", {**_gizmo(), "name": ["/target"]}, "name: expected a name"),
        ("a gizmo's long name", {**_gizmo(), "name": "/" * 10_000}, "name: expected a name"),
        ("a drag start unnamed", {"type": "TransformControlsDragStartMessage"}, "missing name"),
        (
            "a drag end by a number",
            {"type": "TransformControlsDragEndMessage", "name": 5},
            "expected a name",
        ),
        (
            "a command by a map",
            {"type": "CommandTriggerMessage", "uuid": {"a": 1}},
            "expected a name",
        ),
        ("a camera: NaN fov", {**good, "fov": NAN}, "fov: expected a finite number"),
        ("a camera: fov 0", {**good, "fov": 0.0}, "fov: expected an angle"),
        (
            "a camera: zero up",
            {**good, "up_direction": [0, 0, 0]},
            "up_direction: expected a direction",
        ),
        ("a camera: zero quaternion", {**good, "wxyz": [0, 0, 0, 0]}, "expected a quaternion"),
        ("a camera: inf position", {**good, "position": [INF, 0, 0]}, "expected 3 finite numbers"),
        ("a camera: huge image", {**good, "image_width": 10**12}, "expected an integer"),
        ("a camera: negative image", {**good, "image_height": -1}, "expected an integer"),
        ("a camera: float image", {**good, "image_height": 800.5}, "expected an integer"),
        ("a camera: far before near", {**good, "near": 10.0, "far": 1.0}, "0 < near < far"),
        ("a camera: missing fields", {"type": "ViewerCameraMessage"}, "missing"),
    ]


def test_every_malformed_input_is_refused_and_changes_nothing(
    app: App, client: ClientConnection, files: dict[str, Path], loads: list[str]
) -> None:
    """The panel's controls and the message level: each refused (counted once, named), the state
    as it was, no file read; the client still connected and heard afterwards."""
    cases = [(c, m, w) for c, m, w in _bad_gui(app)] + _bad_messages()
    failures = []
    for case, message, what in cases:
        if isinstance(message, dict) and message.get("updates", {}) == {"value": "OUTSIDE"}:
            message = _gui(app.panel.scenario, str(files["outside"]))
        text = _refused(app, client, message)
        if what not in text:
            failures.append(f"{case}: {text}")
    assert not failures, "\n".join(failures)
    assert loads == []
    # and the client is still heard: a good value goes through
    _send(client, _gui(app.panel.ghost, True))
    wait_until(lambda: app.session.ghost_on, "the ghost on")
    _send(client, _gui(app.panel.ghost, False))
    wait_until(lambda: not app.session.ghost_on, "the ghost off")
    print(f"\n{len(cases)} malformed panel and message inputs refused")


def test_two_quick_inputs_end_at_the_last_one_sent(
    app: App, client: ClientConnection, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A box ticked and at once unticked: the ghost ends off (the last value sent), though the
    first input's action is still running when the second arrives and its sync then shows the
    ghost on in the control. (viser sets a control's value on its event loop and calls the
    callbacks in its thread pool: the second's callback read the control the first's sync had
    overwritten and the ghost stayed on, seen under load in CI.)"""
    session, ghost = app.session, app.panel.ghost
    assert not session.ghost_on
    entered, release = threading.Event(), threading.Event()
    set_ghost = session.set_ghost
    calls: list[bool] = []  # the values the inputs' actions were called with, as called
    done: list[bool] = []  # and as they finished

    def slow_first(on: bool) -> None:
        calls.append(on)
        if len(calls) == 1:
            entered.set()
            assert release.wait(TIMEOUT), "the test never released the first input"
        set_ghost(on)
        done.append(on)

    monkeypatch.setattr(session, "set_ghost", slow_first)
    _send(client, _gui(ghost, True))
    assert entered.wait(TIMEOUT), "the first input's callback never ran"
    _send(client, _gui(ghost, False))
    wait_until(
        lambda: app.guard.inputs.latest(ghost) is False, "the second input through the filter"
    )
    wait_until(lambda: ghost.value is False, "viser's control holding the second input")
    release.set()
    wait_until(lambda: len(done) == 2, "both inputs' actions")
    assert calls == [True, False] and done == [True, False], (calls, done)
    assert not session.ghost_on, "the ghost on: the first input applied last"
    wait_until(lambda: ghost.value is False, "the box unticked (the second input's sync)")
    monkeypatch.undo()
    set_ghost(False)


def test_a_finite_nonzero_quaternion_is_normalised(app: App, client: ClientConnection) -> None:
    """Stored (and re-sent) as the unit quaternion; during a drag (the draw loop leaves a dragged
    gizmo alone)."""
    g = app.scene.target_gizmo
    here = [float(x) for x in app.session.target().translation]
    accepted = app.guard.accepted["input"]
    _send(client, {"type": "TransformControlsDragStartMessage", "name": "/target", "owner": ""})
    wait_until(lambda: app.scene.dragging, "the drag")
    _send(client, _gizmo(wxyz=[0.0, 0.0, 0.0, 5.0], position=here))
    wait_until(lambda: np.allclose(g.wxyz, [0.0, 0.0, 0.0, 1.0], atol=0), "the gizmo's turn")
    assert app.guard.accepted["input"] > accepted
    _send(client, _gizmo(wxyz=[1e300, 0.0, 0.0, 1e300], position=here))  # (its norm overflows)
    wait_until(lambda: np.allclose(g.wxyz, [0.5**0.5, 0.0, 0.0, 0.5**0.5]), "the gizmo's turn")
    _send(client, {"type": "TransformControlsDragEndMessage", "name": "/target", "owner": ""})
    wait_until(lambda: not app.scene.dragging, "the drag's end")
    assert unit_quaternion([3, 0, 4, 0]) == [0.6, 0.0, 0.8, 0.0]
    assert unit_quaternion([5e-324, 0, 0, 0]) == [1.0, 0.0, 0.0, 0.0]
    for bad in ([0, 0, 0, 0], [NAN, 1, 0, 0], [1, 0, 0], "1000", [True, 0, 0, 0]):
        with pytest.raises(RefusedInputError, match="expected a quaternion"):
            unit_quaternion(bad)


def test_a_position_beyond_the_targets_range_is_refused_by_the_session(
    app: App, client: ClientConnection
) -> None:
    """Finite (viser takes it), but no target: the session's own check, named. (In a drag, as a
    browser sends it: the draw loop puts a gizmo no one drags back on the target.)"""
    goal = app.session.goal
    _send(client, {"type": "TransformControlsDragStartMessage", "name": "/target", "owner": ""})
    wait_until(lambda: app.scene.dragging, "the drag")
    _send(client, _gizmo(position=[100.0, 0.0, 0.3]))

    def refused() -> bool:
        return any(t.startswith("refused (gizmo): gizmo: expected coordinates within ±10 m")
                   for t in app.session.messages.texts())  # fmt: skip

    wait_until(refused, "the session's refusal")
    now = app.session.goal
    assert now is goal or (
        now is not None and goal is not None and np.array_equal(now.translation, goal.translation)
    )
    _send(client, {"type": "TransformControlsDragEndMessage", "name": "/target", "owner": ""})
    wait_until(lambda: not app.scene.dragging, "the drag's end")
    # and the gizmo back on the target (the draw loop's), for every client
    here = app.session.target().translation
    wait_until(lambda: np.allclose(app.scene.target_gizmo.position, here), "the gizmo back")


def _replay(app: App) -> list[dict[str, Any]]:
    """What a client connecting now is sent, up to the end of viser's replay (sent on connection;
    no camera, so no App's callback for it)."""
    out: list[dict[str, Any]] = []
    ws = _connect(app)
    with ws:
        deadline = time.monotonic() + TIMEOUT
        while not any(m.get("type") == "ReplayDoneMessage" for m in out):
            assert time.monotonic() < deadline, "no end of the replay"
            frame = ws.recv(timeout=TIMEOUT)
            assert isinstance(frame, bytes)
            size, packed = (
                int.from_bytes(frame[:8], "little"),
                int.from_bytes(frame[8:16], "little"),
            )
            inner = zstandard.ZstdDecompressor().decompress(
                frame[16 : 16 + packed], max_output_size=size
            )
            out += msgspec.msgpack.decode(inner)["messages"]
    return out


def test_nothing_refused_is_re_sent_to_a_new_client(app: App, client: ClientConnection) -> None:
    """After the malformed inputs (this module's tests before), a new client's replay: the target
    gizmo's poses finite and unit, no path, no foreign name, no rewritten option."""
    for message in [*_bad_gui(app)[:3], (None, _gizmo(wxyz=[0, 0, 0, 0]), None)]:
        _refused(app, client, message[1])
    messages = _replay(app)
    assert messages
    poses = [m for m in messages if m.get("name") == "/target"]
    assert poses
    for m in poses:
        if "wxyz" in m:
            q = np.asarray(m["wxyz"], dtype=float)
            assert np.all(np.isfinite(q)) and abs(np.linalg.norm(q) - 1.0) < 1e-9, m
        if "position" in m:
            assert np.all(np.isfinite(np.asarray(m["position"], dtype=float))), m
    text = repr(messages)
    for bad in ("/etc/passwd", "outside_copy", "Pwned", "DropTables", "rm -rf", "free fall"):
        assert bad not in text, bad


# -- the scenario list ------------------------------------------------------------------------------
def test_the_scenario_list_is_the_servers(app: App, files: dict[str, Path]) -> None:
    names = list(app.panel.scenario.options)
    assert names == app.catalogue.names
    assert names[: len(scenario_spec.shipped())] == scenario_spec.shipped()
    assert names[-1] == str(files["offered"]) and str(files["outside"]) not in names


def test_a_path_in_the_dropdown_is_never_loaded(
    app: App, client: ClientConnection, files: dict[str, Path], loads: list[str]
) -> None:
    """Set from a client, a path is refused by the input filter (above); put there by any other
    means (server side, here), Load still names only an entry: refused, nothing read."""
    world = app.session.world
    original = app.panel.scenario.value
    for path in (
        str(files["outside"]),
        "/etc/passwd",
        "scenarios/../scenarios/point_to_point.toml",
    ):
        app.panel.scenario.value = path  # type: ignore[misc]  # (no client can: the filter refuses)
        _send(client, _gui(app.panel.load, "Load scenario"))
        name = Path(path).name

        def refused(name: str = name) -> bool:
            return any(t.startswith("refused (Load scenario): Scenario: expected one of the scenarios "
                                    "this server offers") and name in t
                       for t in app.session.messages.texts())  # fmt: skip

        wait_until(refused, f"the refusal of {path}")
        # the refusal's sync shows the entry in force again, after its message: waited for, or
        # it may put the entry back over the next path before that path's Load reads it (seen
        # in a clean clone's CI: the entry loaded instead of the path refused)
        wait_until(lambda: app.panel.scenario.value == original, "the entry in force shown again")
        assert app.session.world is world
    assert loads == []
    with pytest.raises(ValueError, match=r"nothing was read"):
        app.load_entry(str(files["outside"]))
    with pytest.raises(ValueError, match=r"got \['point_to_point'\]"):
        app.load_entry(["point_to_point"])
    assert loads == []
    app.panel.scenario.value = original  # type: ignore[misc]


def test_an_offered_entry_loads_by_its_name(
    app: App, client: ClientConnection, files: dict[str, Path]
) -> None:
    _send(client, _gui(app.panel.scenario, str(files["offered"])))
    wait_until(lambda: app.panel.scenario.value == str(files["offered"]), "the choice")
    _send(client, _gui(app.panel.load, "Load scenario"))
    wait_until(
        lambda: app.entry == str(files["offered"]) and not app.loading, "the offered scenario"
    )
    assert app.session.world.base.name == "offered_copy"
    app.load_entry("point_to_point")
    if app.session.playing:
        app.toggle_play()
    assert app.session.world.base.name == "point_to_point"


def test_the_panel_checks_a_controls_value_by_its_kind(app: App) -> None:
    """gui_value, the filter's and the panel's one check, for every kind of control the panel has."""
    p = app.panel
    assert gui_value(p.record, True) is True
    assert gui_value(p.weight, 2) == 2.0 and gui_value(p.target, (1, 2, 3)) == [1.0, 2.0, 3.0]
    assert gui_value(p.mode, p.mode.options[0]) == p.mode.options[0]
    assert gui_value(p.load, "Load scenario") == "Load scenario"
    for handle, value in ((p.record, 0), (p.weight, NAN), (p.target, (1, 2)), (p.mode, "x"),
                          (p.run, "Explode"), (p.readouts, "x")):  # fmt: skip
        with pytest.raises(RefusedInputError):
            gui_value(handle, value, handle.label if hasattr(handle, "label") else None)


# -- meshes ---------------------------------------------------------------------------------------
def _urdf(folder: Path, mesh: str) -> Path:
    path = folder / "r.urdf"
    path.write_text(f"""<robot name="r">
<link name="a"><visual><geometry><box size="0.1 0.1 0.1"/></geometry></visual></link>
<link name="b"><visual><geometry><mesh filename="{mesh}"/></geometry></visual></link>
<joint name="j" type="revolute"><parent link="a"/><child link="b"/><axis xyz="0 0 1"/>
<limit lower="-1" upper="1" effort="1" velocity="1"/></joint></robot>
""")
    return path


def test_a_mesh_not_found_is_named(tmp_path: Path) -> None:
    urdf, why = urdf_with_meshes(_urdf(tmp_path, "meshes/none.stl"))
    assert urdf is None and why == (
        f"1 of 1 meshes not found: b: 'meshes/none.stl' (no file {str(tmp_path / 'meshes/none.stl')!r})"
    )
    urdf, why = urdf_with_meshes(_urdf(tmp_path, "package://no_such_package/m.stl"))
    assert (
        urdf is None
        and "b: 'package://no_such_package/m.stl' (package 'no_such_package' not found" in str(why)
    )
    urdf, why = urdf_with_meshes(tmp_path / "gone.urdf")  # (removed since the model was built)
    assert urdf is None and "could not be read to draw it" in str(why)
    (tmp_path / "x.urdf").write_text("<robot name='x'><link name='a'/></robot>")
    assert urdf_with_meshes(tmp_path / "x.urdf") == (None, None)  # no visual: the model's drawn


def test_a_mesh_that_loads_is_drawn(tmp_path: Path) -> None:
    import trimesh

    trimesh.creation.box((0.1, 0.1, 0.1)).export(tmp_path / "m.stl")
    for mesh in ("m.stl", str(tmp_path / "m.stl"), f"file://{tmp_path / 'm.stl'}"):
        urdf, why = urdf_with_meshes(_urdf(tmp_path, mesh))
        assert urdf is not None and why is None and len(urdf.scene.geometry) == 2, mesh
    (tmp_path / "bad.stl").write_bytes(b"not a mesh")
    urdf, why = urdf_with_meshes(_urdf(tmp_path, "bad.stl"))
    assert urdf is None and why is not None and ("could not be loaded" in why), why


def _talos_available() -> bool:
    try:
        resolve_path("package://talos_data/robots/talos_reduced.urdf")
        return True
    except Exception:
        return False


@pytest.mark.skipif(not _talos_available(), reason="example-robot-data is not installed")
def test_a_robot_with_a_mesh_not_found_says_so_in_the_ui_and_the_log(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """talos_lift with its URDF copied and two visual meshes pointed nowhere (a file, a package):
    drawn as primitives, each named (its link, the file as written, where it was looked for)."""
    (tmp_path / "robots").mkdir()
    text = resolve_path("package://talos_data/robots/talos_reduced.urdf").read_text()
    prefix = "package://example-robot-data/robots/talos_data/meshes/"
    text = text.replace(f"{prefix}torso/torso_2.STL", "../meshes/nowhere.stl", 1)
    text = text.replace(f"{prefix}head/head_1.stl", "package://no_such_pkg/x.stl", 1)
    (tmp_path / "robots" / "talos.urdf").write_text(text)
    scenario = (ROOT / "scenarios" / "talos_lift.toml").read_text()
    scenario = scenario.replace(
        "package://talos_data/robots/talos_reduced.urdf", "robots/talos.urdf"
    )
    (tmp_path / "lift.toml").write_text(scenario)
    with caplog.at_level(logging.WARNING, logger="qpctrl.ui"):
        application = App(port=0, scenario=str(tmp_path / "lift.toml"))
    try:
        assert not application.scene.meshes
        shown = [t for t in application.session.messages.texts() if "meshes not found" in t]
        assert len(shown) == 1, application.session.messages.texts()
        assert shown[0].startswith("talos: drawn as primitives: 2 of 47 meshes not found: ")
        assert "torso_2_link: '../meshes/nowhere.stl' (no file " in shown[0]
        assert (
            "head_1_link: 'package://no_such_pkg/x.stl' (package 'no_such_pkg' not found"
            in shown[0]
        )
        assert [
            r.getMessage() for r in caplog.records if "meshes not found" in r.getMessage()
        ] == shown
        application.reset()  # (kept while this robot is shown)
        assert any("meshes not found" in t for t in application.session.messages.texts())
        application.load("point_to_point")  # a robot without a URDF: nothing to say
        assert not any("meshes not found" in t for t in application.session.messages.texts())
    finally:
        application.close()


def test_the_shipped_urdf_robot_is_drawn_with_its_meshes() -> None:
    if not _talos_available():
        pytest.skip("example-robot-data is not installed")
    urdf, why = urdf_with_meshes(resolve_path("package://talos_data/robots/talos_reduced.urdf"))
    assert urdf is not None and why is None
