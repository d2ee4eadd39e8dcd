"""The browser UI's command line: every bad input exit 2 with one line naming the option, before
any server starts (a busy --port among them: viser would move on to another); --port 0 serves on
a free port it prints; Ctrl-C or SIGTERM stops it cleanly (exit 0), a second Ctrl-C at once."""

from __future__ import annotations

import contextlib
import io
import os
import select
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from types import ModuleType

import pytest
import viser

from qpctrl.ui import app as ui_app

ROOT = Path(__file__).resolve().parents[1]


def _main(app_module: ModuleType, argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = app_module.main(argv)
    return code, out.getvalue(), err.getvalue()


def _deep(tmp_path: Path) -> str:
    path = tmp_path / "deep.toml"
    path.write_text("[initial]\nRElbowRoll = " + "[" * 3000 + "]" * 3000 + "\n")
    return str(path)


BAD = [
    (["--port", "70000"], "--port: expected an integer in [0, 65535]"),
    (["--port", "-1"], "--port: expected an integer in [0, 65535]"),
    (["--rate", "nan"], "--rate: expected a finite number in [1, 1000] (Hz)"),
    (["--rate", "0"], "--rate: expected a finite number in [1, 1000] (Hz)"),
    (["--rate", "1e9"], "--rate: expected a finite number in [1, 1000] (Hz)"),
    (["--scenario", "point_to_pint"], "did you mean 'point_to_point'"),
    (["--scenario", "/nowhere/x.toml"], "/nowhere/x.toml"),
    (["--scenario", "DEEP"], "nested too deeply"),
    (["--host", "10.255.255.254"], "--host: cannot serve on '10.255.255.254'"),
    (["--host", "bad..host"], "--host: cannot serve on 'bad..host'"),
    (["--allow-origin", "evil.example"], "--allow-origin: expected an origin as a browser sends it, http(s)://HOST[:PORT] (no path), got 'evil.example'"),
    (["--allow-origin", "*"], "--allow-origin: expected an origin as a browser sends it"),
    (["--allow-origin", "https://ui.example.org/app"], "got 'https://ui.example.org/app'"),
    (["--allow-origin", "ftp://ui.example.org"], "--allow-origin: expected an origin"),
    (["--scenario", "point_to_point", "--scenario", "/nowhere/y.toml"], "scenario: no file '/nowhere/y.toml'"),
    (["--scenario", "point_to_point", "--scenario", "point_to_pint"], "did you mean 'point_to_point'"),
]  # fmt: skip


@pytest.mark.parametrize(("argv", "expected"), BAD, ids=[" ".join(a) for a, _ in BAD])
def test_bad_input_exits_2_in_one_line(
    app_module: ModuleType, tmp_path: Path, argv: list[str], expected: str
) -> None:
    argv = [_deep(tmp_path) if a == "DEEP" else a for a in argv]
    code, out, err = _main(app_module, argv)
    assert code == 2, out + err
    assert err.startswith("app: ") and err.count("\n") == 1 and "Traceback" not in err, err
    assert expected in err, err
    assert "qpctrl UI at" not in out  # no server was started


def test_a_bad_type_is_argparses_message(app_module: ModuleType) -> None:
    code, _, err = _main(app_module, ["--port", "x"])
    assert code == 2 and "argument --port: invalid int value: 'x'" in err


def test_a_busy_port_is_an_error_naming_it(app_module: ModuleType) -> None:
    """viser would move on to the next free port: the app says the port is taken (exit 2)."""
    with socket.socket() as holder:
        holder.bind(("127.0.0.1", 0))
        holder.listen()
        port = holder.getsockname()[1]
        code, out, err = _main(app_module, ["--port", str(port)])
    assert code == 2, out + err
    assert err == (
        f"app: --port {port}: cannot serve on 127.0.0.1:{port}: Address already in use (another "
        "program serves there); choose another port, or --port 0 for any free one\n"
    )
    assert "qpctrl UI at" not in out


def test_a_port_taken_as_the_ui_starts_is_an_error_too(
    app_module: ModuleType, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Taken between the check and viser's bind (viser then serves on the next port): refused,
    the server it started stopped."""
    monkeypatch.setattr(ui_app, "_check_address", lambda host, port: None)
    stopped: list[int] = []  # the ports of the servers stopped
    stop = viser.ViserServer.stop

    def spy(server: viser.ViserServer) -> None:
        stopped.append(server.get_port())
        stop(server)

    monkeypatch.setattr(viser.ViserServer, "stop", spy)
    with socket.socket() as holder:
        holder.bind(("127.0.0.1", 0))
        holder.listen()
        port = holder.getsockname()[1]
        with pytest.raises(ValueError, match=rf"^--port {port}: cannot serve on 127.0.0.1:{port}: "
                           "another program took it as the UI started; choose another port, or "
                           "--port 0 for any free one$"):  # fmt: skip
            app_module.App(port=port)
    assert [p for p in stopped if p != port] == stopped and len(stopped) == 1  # the next one's


def test_port_0_serves_on_a_free_port_it_names(app_module: ModuleType) -> None:
    app = app_module.App(port=0)
    try:
        assert app.port > 0 and app.url == f"http://127.0.0.1:{app.port}"
        with socket.create_connection(("127.0.0.1", app.port), timeout=30):
            pass
    finally:
        app.close()


def _start(*extra: str) -> tuple[subprocess.Popen[bytes], str]:
    proc = subprocess.Popen(
        [sys.executable, str(ROOT / "app.py"), "--port", "0", *extra],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
    )  # fmt: skip
    assert proc.stdout is not None
    seen, deadline = b"", time.monotonic() + 120
    while b"qpctrl UI at" not in seen and time.monotonic() < deadline and proc.poll() is None:
        if select.select([proc.stdout], [], [], 0.1)[0]:
            seen += os.read(proc.stdout.fileno(), 4096)
    assert b"qpctrl UI at http://127.0.0.1:" in seen, seen
    port = int(seen.split(b"qpctrl UI at http://127.0.0.1:", 1)[1].split(b" ", 1)[0])
    assert port > 0  # --port 0: the one it got, printed
    return proc, seen.decode()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_stops_the_ui_cleanly(sig: signal.Signals) -> None:
    proc, _ = _start()
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err.decode()
    assert out.decode().rstrip().endswith("stopped") and b"Traceback" not in err


def test_main_gives_the_signal_handlers_back(app_module: ModuleType) -> None:
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    assert _main(app_module, ["--rate", "0"])[0] == 2
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before
