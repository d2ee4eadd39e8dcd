"""A run's output folder: usable before the first step, held by one run at a time, written whole.

:class:`OutputFolder` (a context manager):

- **opened before the run**: the folder is created if needed and must be a writable folder (a file,
  ``/dev/null``, a folder of ``/proc`` or a read-only one is refused at once, naming ``--out``);
- **locked**: the run holds an exclusive lock (``fcntl.flock``) on the folder itself and says who
  it is in ``.qpctrl.run``; a second run into the folder is refused with the first one's pid, run
  and start. The lock goes with the process (a killed run leaves no stale lock);
- **written whole**: every file is written under a temporary name (:meth:`stage`) and the set is
  committed at the end (:meth:`commit`) through a journal ``.qpctrl.commit``: it lists the renames
  (metrics.json last) and the old set's files that the new one does not have; it is written
  atomically before any rename, and a run that finds one (the commit was cut short by a crash:
  the folder is then unmarked, without metrics.json) completes it first. So metrics.json, when
  there, always describes the set beside it (its run id, status and files); a killed or failed run
  leaves the previous set as it was, and its temporary files are removed on the way out (or by the
  next run). Interrupts (SIGINT, SIGTERM) are held back during the commit.

:func:`safe_name` turns a scenario's name into a folder name that stays inside its parent.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import re
import signal
import time
from collections.abc import Iterator
from pathlib import Path
from types import TracebackType
from typing import Any

from qpctrl.checks import shorten_path

HOLDER = ".qpctrl.run"
JOURNAL = ".qpctrl.commit"
METRICS = "metrics.json"
#: the files of a set written before metrics.json listed them (older versions)
_KNOWN = re.compile(r"^(trajectory[\w.-]*\.(npz|csv)|joints\.png|errors\.png|metrics\.json)$")


class OutputError(OSError):
    """The outputs could not be written (the folder keeps its previous set)."""


class FolderError(ValueError):
    """The output folder cannot be used: its message names the option and the folder."""


def safe_name(name: str, limit: int = 64) -> str:
    """A folder name from any text: letters, digits, ``.``, ``_`` and ``-`` kept, anything else
    (``/``, ``..``, spaces, NUL) an underscore, at most ``limit`` characters, never ``.`` or ``..``
    or empty (then ``"scenario"``)."""
    cleaned = re.sub(r"[^A-Za-z0-9._-]", "_", name)[:limit].lstrip(".")
    return cleaned or "scenario"


class OutputFolder:
    """See the module docstring. ``field`` names the option in messages (``--out``)."""

    def __init__(self, path: str | Path, label: str, field: str = "--out") -> None:
        self.path = Path(path)
        self.label = label
        self.field = field
        self.token = f"{os.getpid()}-{time.monotonic_ns()}"
        self._staged: dict[str, Path] = {}
        self._lock_fd: int | None = None

    # -- opening: usable, locked, recovered ---------------------------------------------------------
    def __enter__(self) -> OutputFolder:
        self.open()
        return self

    def __exit__(
        self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def open(self) -> None:
        where = f"{self.field}: {shorten_path(self.path)}"
        if self.path.exists() and not self.path.is_dir():
            raise FolderError(f"{where} is not a folder")
        try:
            self.path.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise FolderError(f"{where} cannot be made: {exc.strerror or exc}") from None
        try:
            fd = os.open(self.path, os.O_RDONLY | os.O_DIRECTORY)
        except OSError as exc:
            raise FolderError(f"{where} cannot be opened: {exc.strerror or exc}") from None
        take_lock(fd, self.path / HOLDER, f"{where} is in use by another run", "folder")
        try:
            holder = self.path / f"{HOLDER}.{self.token}.tmp"  # the folder takes files: written
            holder.write_text(holder_text(self.label))
            os.replace(holder, self.path / HOLDER)
        except OSError as exc:
            os.close(fd)
            raise FolderError(f"{where} cannot be written: {exc.strerror or exc}") from None
        self._lock_fd = fd
        self._recover()

    def close(self) -> None:
        """Remove what was staged and not committed, and let the folder go (interrupts held back
        meanwhile, so a second Ctrl-C cannot leave a temporary file behind)."""
        with interrupts_held():
            for tmp in self._staged.values():
                tmp.unlink(missing_ok=True)
            self._staged.clear()
            if self._lock_fd is not None:
                (self.path / HOLDER).unlink(missing_ok=True)
                os.close(self._lock_fd)  # releases the flock
                self._lock_fd = None

    @contextlib.contextmanager
    def writing(self) -> Iterator[None]:
        """Around the writing of staged files: an OSError (a full disk, ``ulimit -f``) becomes an
        :class:`OutputError` saying the folder keeps its previous outputs."""
        try:
            yield
        except OutputError:
            raise
        except OSError as exc:
            raise self._failed(exc) from None

    def _failed(self, exc: OSError) -> OutputError:
        return OutputError(
            exc.errno,
            f"could not write the outputs in {shorten_path(self.path)}: {exc.strerror or exc}; "
            "the folder keeps its previous outputs",
        )

    # -- writing ------------------------------------------------------------------------------------
    def stage(self, name: str) -> Path:
        """The temporary path to write file ``name`` to (it takes its name at :meth:`commit`)."""
        if self._lock_fd is None:
            raise RuntimeError("the output folder is not open")
        if "/" in name or name in ("", ".", "..") or name.startswith("."):
            raise ValueError(f"stage: {name!r} is not a file name of this folder")
        tmp = self.path / f".{name}.{self.token}.tmp"
        self._staged[name] = tmp
        return tmp

    def commit(self, metrics: dict[str, Any]) -> list[Path]:
        """Write ``metrics`` (with the set's files and this run's id) and give every staged file its
        name, as one set; returns the files' paths, metrics.json last."""
        names = sorted(n for n in self._staged if n != METRICS)
        metrics = {**metrics, "run_id": self.token, "files": [*names, METRICS]}
        try:
            self.stage(METRICS).write_text(json.dumps(metrics, indent=2))
            for name in [*names, METRICS]:
                _fsync(self._staged[name])
        except OSError as exc:
            raise self._failed(exc) from None
        old = self._old_set()
        journal = {
            "remove": sorted((set(old) - set(names)) | ({METRICS} if METRICS in old else set())),
            "rename": [[self._staged[n].name, n] for n in [*names, METRICS]],
        }
        with interrupts_held():
            try:
                tmp = self.path / f"{JOURNAL}.{self.token}.tmp"
                tmp.write_text(json.dumps(journal))
                _fsync(tmp)
                os.replace(tmp, self.path / JOURNAL)
                self._apply(journal)
            except OSError as exc:
                raise OutputError(
                    exc.errno,
                    f"could not commit the outputs in {shorten_path(self.path)}: "
                    f"{exc.strerror or exc}; the next run into the folder completes the commit",
                ) from None
        self._staged.clear()
        return [self.path / n for n in [*names, METRICS]]

    def _old_set(self) -> list[str]:
        """The files of the set in the folder now: metrics.json's list, or the known names."""
        metrics = self.path / METRICS
        try:
            listed = json.loads(metrics.read_text()).get("files")
            if isinstance(listed, list) and all(
                isinstance(n, str) and "/" not in n for n in listed
            ):
                return [n for n in listed if (self.path / n).exists()]
        except (OSError, ValueError, AttributeError):
            pass
        return sorted(p.name for p in self.path.iterdir() if _KNOWN.match(p.name))

    def _apply(self, journal: dict[str, Any]) -> None:
        """Remove the old metrics.json (the folder is unmarked until the new one is in), the old
        files the new set has not, rename the staged files (metrics.json last), drop the journal.
        A commit cut short is replayed the same way: what is done already is skipped."""
        staged_metrics = next(tmp for tmp, name in journal["rename"] if name == METRICS)
        if (self.path / staged_metrics).exists():  # the new metrics.json is not in place yet
            (self.path / METRICS).unlink(missing_ok=True)
        for name in journal["remove"]:
            if name != METRICS:
                (self.path / name).unlink(missing_ok=True)
        for tmp, name in journal["rename"]:
            if (self.path / tmp).exists():
                os.replace(self.path / tmp, self.path / name)
        (self.path / JOURNAL).unlink(missing_ok=True)

    def _recover(self) -> None:
        """Complete a commit that was cut short, and remove a dead run's temporary files."""
        journal = self.path / JOURNAL
        if journal.exists():
            try:
                self._apply(json.loads(journal.read_text()))
            except (ValueError, KeyError, TypeError, StopIteration):
                journal.unlink(missing_ok=True)  # written atomically: never partial, but be safe
        for tmp in self.path.glob(".*.tmp"):
            if f".{self.token}." not in tmp.name:
                tmp.unlink(missing_ok=True)


def take_lock(fd: int, holder: Path, in_use: str, other: str) -> None:
    """An exclusive ``flock`` on ``fd`` (held until it is closed), else FolderError: ``in_use``,
    who holds it (``holder``'s words) and to choose another ``other``; ``fd`` is closed then."""
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        raise FolderError(
            f"{in_use} ({read_holder(holder)}); wait for it to end or choose another {other}"
        ) from None


def holder_text(label: str) -> str:
    """What the holder of a lock says about itself: its pid, its command and its start (JSON; the
    output folders' ``.qpctrl.run`` and the sweep tables' lock files)."""
    return json.dumps(
        {"pid": os.getpid(), "run": label, "since": time.strftime("%Y-%m-%d %H:%M:%S")}
    )


def read_holder(path: Path) -> str:
    """The holder's words (:func:`holder_text`) as a phrase for a message."""
    try:
        info = json.loads(path.read_text()[:4096])
        return f"pid {info.get('pid')}, {info.get('run')}, since {info.get('since')}"
    except (OSError, ValueError, AttributeError):
        return "it has not said who it is yet"


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


#: the signals held back during a commit: Ctrl-C and SIGTERM (which the commands take as Ctrl-C)
HELD_SIGNALS = (signal.SIGINT, signal.SIGTERM)


@contextlib.contextmanager
def interrupts_held() -> Iterator[None]:
    """Hold Ctrl-C and SIGTERM back (in the main thread): a signal meanwhile, or one already
    pending for the Python handler, is delivered to its previous handler once the block is done,
    so a second Ctrl-C's KeyboardInterrupt comes after the commit, never in the middle of it."""
    held: list[tuple[int, Any]] = []
    previous: dict[int, Any] = {}
    try:
        for sig in HELD_SIGNALS:
            previous[sig] = signal.signal(sig, lambda signum, frame: held.append((signum, frame)))
    except ValueError:  # not the main thread: no KeyboardInterrupt can be raised here
        yield
        return
    try:
        yield
    finally:
        for number, before in previous.items():
            signal.signal(number, before)
        if held:
            signum, frame = held[0]
            handler = previous[signum]
            if callable(handler):
                handler(signum, frame)
            elif handler == signal.SIG_DFL and signum == signal.SIGINT:
                raise KeyboardInterrupt
            elif handler == signal.SIG_DFL:  # SIGTERM unhandled: it ends the process, now
                os.kill(os.getpid(), signum)
