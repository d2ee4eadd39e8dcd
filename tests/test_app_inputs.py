"""The browser UI's command line: every bad input exit 2 with one line naming the option, before
any server starts; Ctrl-C or SIGTERM stops it cleanly (exit 0), a second Ctrl-C at once."""

from __future__ import annotations

import contextlib
import io
import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import ModuleType

import pytest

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
    return proc, seen.decode()


@pytest.mark.slow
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
