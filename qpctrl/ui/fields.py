"""Number fields as people expect them: a typed value is applied on Enter, when the field loses
focus or on a click of its stepper arrows, never while it is being typed; the server never
rewrites a field that has focus in any tab; what the user typed (the field's text) is what is
checked, and a refusal names it as typed.

viser (1.1) sends a number field's value on every keystroke that parses as a number (so "-0.04"
arrives as 0, then 0.04) and rewrites the field whenever the server sets it. :class:`Fields`
works around both with a small script of ours that every tab runs (:data:`SCRIPT`, sent once as a
``RunJavascriptMessage``, which viser replays to a tab that connects later):

- In the fields registered here (vector fields and the number boxes of sliders, found by the
  ``<label for=uuid>`` of their row) the script keeps keystrokes from viser's client: the text
  the user types stays as typed (viser's number box would drop an "e" or a letter) and nothing is
  sent while typing.
- The keyboard's Up and Down arrows step the box's text by the field's step (as the stepper
  arrows do; a text that is not a number is left as typed, and refused as such), reported as a
  stepper's click is: the value stepped is committed and checked as a typed one.
- On focus, Enter, Escape, a stepper click or arrow key and a loss of focus it reports one small
  JSON record,
  ``{"u": field uuid, "e": event, "t": the field's texts, "d": whether each was typed into (or
  stepped) since the field got the focus (or was last restored), "s": sequence, "k": the tab's
  token}``,
  through a text field of ours that the script hides (not shown, not reachable by Tab): the
  *channel*. The input filter (:mod:`qpctrl.ui.guard`) checks each record (:func:`parse_record`:
  its size, its JSON shape, a registered field) before viser reads it, and drops a vector field's
  own value updates (a stepper's click sends one; the record that follows is what applies).
- The server keeps which fields each tab has focused (cleared when the tab disconnects): a value
  shown while a field has focus in a tab goes to the other tabs only (:meth:`Fields.show`); the
  tab that had the focus is sent the value in force when it commits or leaves the field.
- A commit (Enter, a stepper, leaving the field) calls the field's ``commit`` with the texts;
  then the committing tab's field is restored to the value in force (the value applied, or the
  one kept when refused): viser's value for that tab, and the texts themselves by the script.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import threading
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import viser
from viser import _messages

from .guard import LOG, RefusedInputError

#: the channel's label (hidden by the script) and the longest record it carries (characters)
CHANNEL_LABEL = "qpctrl typed fields"
MAX_RECORD = 1024
#: the longest text of one number field a record carries (the script cuts longer ones)
MAX_TEXT = 64
#: what a record reports: the field got the focus, Enter, Escape (restore), a stepper's click,
#: the field lost the focus
EVENTS = ("focus", "enter", "escape", "step", "blur")
#: the events that apply the texts
COMMITS = frozenset({"enter", "step", "blur"})
TOKEN = re.compile(r"[a-z0-9]{8,32}")
MAX_SEQ = 2**53  # (a JavaScript number counts exactly up to here)
#: a decimal number as people type it (a Unicode minus accepted): no "nan", "inf", "1_000", hex
NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")


@dataclasses.dataclass(frozen=True)
class Record:
    """One report of the script (see the module docstring)."""

    uuid: str
    event: str
    texts: tuple[str, ...]
    edited: tuple[bool, ...]  #: per text: edited since the focus (or the last restore)
    seq: int
    token: str


def parse_record(value: Any, sizes: Mapping[str, int]) -> Record:
    """A channel's value as a :class:`Record` for one of the fields of ``sizes`` (uuid -> number of
    texts); RefusedInputError saying what is wrong otherwise."""
    what = "typed-field record"
    if not isinstance(value, str):
        raise RefusedInputError(f"{what}: expected text, got a {type(value).__name__}")
    if len(value) > MAX_RECORD:
        raise RefusedInputError(f"{what}: {len(value)} characters, expected at most {MAX_RECORD}")
    try:
        m = json.loads(value)
    except ValueError:
        raise RefusedInputError(f"{what}: not JSON ({value[:40]!r}…)") from None
    if not isinstance(m, dict) or set(m) != {"u", "e", "t", "d", "s", "k"}:
        keys = ", ".join(sorted(map(str, m))) if isinstance(m, dict) else type(m).__name__
        raise RefusedInputError(f"{what}: expected the keys d, e, k, s, t, u, got {keys[:80]}")
    uuid, event, texts, edited, seq, token = m["u"], m["e"], m["t"], m["d"], m["s"], m["k"]
    if not isinstance(uuid, str) or uuid not in sizes:
        raise RefusedInputError(f"{what}: no such field ({str(uuid)[:40]})")
    if event not in EVENTS:
        raise RefusedInputError(
            f"{what}: event {str(event)[:20]}, expected one of {', '.join(EVENTS)}"
        )
    n = sizes[uuid]
    if (
        not isinstance(texts, list)
        or len(texts) != n
        or not all(isinstance(t, str) and len(t) <= MAX_TEXT for t in texts)
    ):
        raise RefusedInputError(
            f"{what}: expected {n} texts of at most {MAX_TEXT} characters for this field"
        )
    if (
        not isinstance(edited, list)
        or len(edited) != n
        or not all(isinstance(d, bool) for d in edited)
    ):
        raise RefusedInputError(f"{what}: expected {n} true or false (edited) for this field")
    if isinstance(seq, bool) or not isinstance(seq, int) or not 0 <= seq < MAX_SEQ:
        raise RefusedInputError(f"{what}: the sequence number is not a count")
    if not isinstance(token, str) or not TOKEN.fullmatch(token):
        raise RefusedInputError(f"{what}: the tab's token is not 8 to 32 letters and digits")
    return Record(uuid, event, tuple(texts), tuple(edited), seq, token)


def _bound(x: float) -> str:
    return f"{x:g}".replace("-", "−")


def range_words(low: float, high: float, unit: str = "") -> str:
    """A range in words, the unit after it: "from −10 to 10 m"."""
    return f"from {_bound(low)} to {_bound(high)}" + (f" {unit}" if unit else "")


def quoted(text: str) -> str:
    """A typed text quoted for a message ("" for an empty field)."""
    return "nothing (an empty field)" if not text.strip() else f"“{text.strip()}”"


def parse_number(text: str, field: str, low: float, high: float, unit: str = "") -> float:
    """A field's text as a number within [low, high]; ValueError naming ``field``, the text as
    typed and the range in words otherwise (NaN, infinities, text and an empty field refused).
    ``field`` may be empty (a lone number box: the message names the control)."""
    expected = f"expected a number {range_words(low, high, unit)}"
    what = f"{field} {quoted(text)}" if field else quoted(text)
    clean = text.strip().replace("−", "-")
    if not NUMBER.fullmatch(clean):
        raise ValueError(f"{what} is not a number; {expected}")
    v = float(clean)
    if not math.isfinite(v):
        raise ValueError(f"{what} is too large a number; {expected}")
    if not low <= v <= high:
        raise ValueError(f"{what} is outside the range; {expected}")
    return v


def number_text(v: float, digits: int) -> str:
    """A number as a field shows it: rounded to ``digits`` decimals, no trailing zeros."""
    r = round(float(v), digits)
    text = f"{r:.{digits}f}"
    if "." in text:
        text = text.rstrip("0").rstrip(".")
    return "0" if text in ("-0", "") else text


@dataclasses.dataclass
class _Field:
    handle: Any
    size: int  #: its number inputs: 3 (a vector) or 1 (a slider's number box)
    digits: int  #: decimals shown
    commit: Callable[[tuple[str, ...], tuple[bool, ...]], None]
    drafts: bool  #: its own value updates are drafts (a vector's): dropped by the input filter
    step: float  #: what a stepper arrow (and the keyboard's Up and Down arrows) adds or takes


#: the script every tab runs (see the module docstring); %CONFIG% is replaced by the registry
SCRIPT = r"""
(() => {
  const CONFIG = %CONFIG%;
  if (window.__qpctrlFields) { window.__qpctrlFields.configure(CONFIG); return; }
  let config = CONFIG;
  let seq = 0;
  const token = Array.from(crypto.getRandomValues(new Uint8Array(12)),
                           (b) => (b % 36).toString(36)).join("");
  const setValue = Object.getOwnPropertyDescriptor(HTMLInputElement.prototype, "value").set;
  // The field (registered uuid, its row, its number inputs) an element is in, or null.
  const fieldOf = (el) => {
    let a = el instanceof Element ? el : null;
    for (let i = 0; a && i < 10; i++, a = a.parentElement) {
      const labels = a.querySelectorAll("label[for]");
      if (labels.length > 1) return null;
      if (labels.length === 1) {
        const uuid = labels[0].htmlFor;
        if (!(uuid in config.fields)) return null;
        const inputs = Array.from(a.querySelectorAll('input[inputmode="decimal"]'));
        if (inputs.length === config.fields[uuid]) return { uuid, row: a, inputs };
      }
    }
    return null;
  };
  const rowOf = (uuid) => {
    const label = document.querySelector(`label[for="${CSS.escape(uuid)}"]`);
    return label ? fieldOf(label) : null;
  };
  // The channel: a text field of ours, hidden; a record is typed into it as a user would.
  let channel = null;
  const findChannel = () => {
    if (channel && channel.isConnected) return channel;
    const label = document.querySelector(`label[for="${CSS.escape(config.channel)}"]`);
    if (!label) return null;
    let box = label;
    for (let i = 0; box && i < 10 && !box.querySelector("input"); i++) box = box.parentElement;
    const input = box ? box.querySelector("input") : null;
    if (!input) return null;
    const outer = box.parentElement || box;  // the component's own padded box
    outer.style.display = "none";
    outer.setAttribute("aria-hidden", "true");
    input.tabIndex = -1;
    channel = input;
    return channel;
  };
  // The field being edited: when its row goes (hidden while focused) the server is told it was
  // left (nothing applied), as no focusout comes.
  let active = null;
  new MutationObserver(() => {
    if (!channel || !channel.isConnected) findChannel();
    if (active && !active.inputs[0].isConnected) {
      const gone = active;
      active = null;
      send(gone, "blur", true);
    }
  }).observe(document.documentElement, { childList: true, subtree: true });
  // Per field: the boxes typed into (or stepped) since it got the focus or was last restored.
  const edits = new Map();
  const touch = (field, input) => {
    const k = field.inputs.indexOf(input);
    if (k < 0) return;
    if (!edits.has(field.uuid)) edits.set(field.uuid, new Set());
    edits.get(field.uuid).add(k);
  };
  const send = (field, event, untouched = false) => {
    const input = findChannel();
    if (!input) return;
    seq += 1;
    if (event === "focus") edits.delete(field.uuid);
    const touched = edits.get(field.uuid) || new Set();
    const texts = field.inputs.map((i) => i.value.slice(0, %MAX_TEXT%));
    const edited = field.inputs.map((_, k) => !untouched && touched.has(k));
    const record = JSON.stringify({ u: field.uuid, e: event, t: texts, d: edited, s: seq,
                                    k: token });
    setValue.call(input, record);
    input.dispatchEvent(new Event("input", { bubbles: true }));
  };
  const own = (e) => {
    const t = e.target;
    return t instanceof HTMLInputElement ? fieldOf(t) : null;
  };
  // Typing: kept from viser's client (the text stays as typed; nothing is sent).
  const keep = (e) => {
    const field = own(e);
    if (!field) return;
    e.stopImmediatePropagation();
    if (e.type === "input") touch(field, e.target);
  };
  for (const type of ["beforeinput", "input", "change", "keypress", "keyup", "paste", "cut",
                      "compositionstart", "compositionupdate", "compositionend"]) {
    document.addEventListener(type, keep, true);
  }
  document.addEventListener("keydown", (e) => {
    const field = own(e);
    if (!field) return;
    e.stopImmediatePropagation();
    if (e.key === "Enter") { e.preventDefault(); send(field, "enter"); }
    else if (e.key === "Escape") { e.preventDefault(); send(field, "escape"); }
    else if (e.key === "ArrowUp" || e.key === "ArrowDown") {
      e.preventDefault();
      stepText(field, e.target, e.key === "ArrowUp" ? 1 : -1);
    }
  }, true);
  // The keyboard's Up and Down arrows: the box's text stepped by the field's step (to the
  // decimals of the step or of the text, whichever has more), then applied as a stepper's click.
  // A text that is not a number (as the server reads one) is left as typed: the server refuses it.
  const NUMBER = /^[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?$/;
  const decimals = (text) => {
    const m = /\.(\d*)/.exec(text);
    return m && !/[eE]/.test(text) ? m[1].length : 0;
  };
  const stepText = (field, input, sign) => {
    const step = config.steps[field.uuid];
    const text = input.value.trim().replace("\u2212", "-");
    if (step && NUMBER.test(text)) {
      const next = Number(text) + sign * step;
      const digits = Math.min(Math.max(decimals(text), decimals(String(step))), 12);
      let shown = next.toFixed(digits);
      if (shown.includes(".")) shown = shown.replace(/0+$/, "").replace(/\.$/, "");
      if (shown === "-0") shown = "0";
      if (Number.isFinite(next)) setValue.call(input, shown);
    }
    touch(field, input);
    send(field, "step");
  };
  document.addEventListener("focusin", (e) => {
    const field = own(e);
    if (field && !field.row.contains(e.relatedTarget)) { active = field; send(field, "focus"); }
  }, true);
  document.addEventListener("focusout", (e) => {
    const field = own(e);
    if (field && !field.row.contains(e.relatedTarget)) { active = null; send(field, "blur"); }
  }, true);
  // A stepper's click: its step is viser's; the field's texts then are applied.
  document.addEventListener("click", (e) => {
    if (!(e.target instanceof Element) || !e.target.closest('[class*="NumberInput-control"]')) return;
    const field = fieldOf(e.target);
    if (!field) return;
    const box = field.inputs.find((i) => i.parentElement && i.parentElement.contains(e.target));
    if (box) touch(field, box);
    requestAnimationFrame(() => { const f = rowOf(field.uuid); if (f) send(f, "step"); });
  }, true);
  window.__qpctrlFields = {
    configure: (c) => { config = c; },
    // The server's value in force, as texts (as viser's client shows them).
    restore: (uuid, texts) => {
      const field = rowOf(uuid);
      if (!field) return;
      field.inputs.forEach((input, i) => {
        if (input.value !== texts[i]) setValue.call(input, texts[i]);
      });
      edits.delete(uuid);
    },
  };
  findChannel();
})();
"""


class Fields:
    """The typed fields of one server (see the module docstring): :meth:`vector` and
    :meth:`slider` register a field with what commits its texts, :meth:`start` sends the script
    (after the registrations), :meth:`show` puts a value in force in a field."""

    def __init__(self, server: viser.ViserServer) -> None:
        self.server = server
        self._fields: dict[str, _Field] = {}
        self._lock = threading.RLock()
        #: per client: the fields it has focused
        self._focus: dict[int, set[str]] = {}
        #: fields whose value in force was not broadcast (two tabs had them focused)
        self._unsent: set[str] = set()
        self._last: dict[int, int] = {}  #: per client: the last record's sequence number
        self._worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="qpctrl-fields")
        self.records = 0  #: records handled (commits and focus changes)
        self.channel = server.gui.add_text(CHANNEL_LABEL, "", order=1e9)
        self.channel._impl.sync_cb = None  # a tab's record is not sent to the other tabs
        self.channel.on_update(self._on_record)
        server.on_client_disconnect(self._disconnected)
        self._started = False

    # -- registration -------------------------------------------------------------------------------
    def vector(
        self,
        handle: Any,
        digits: int,
        commit: Callable[[tuple[str, ...], tuple[bool, ...]], None],
    ) -> None:
        """A vector field (three numbers), shown to ``digits`` decimals, stepped by its
        handle's ``step``; ``commit(texts, edited)`` applies the three texts as typed
        (``edited``: which the user edited; the others are the value in force as the field
        showed it)."""
        handle.precision = digits
        step = float(handle.step)
        self._fields[handle._impl.uuid] = _Field(handle, 3, digits, commit, True, step)

    def slider(
        self, handle: Any, commit: Callable[[tuple[str, ...], tuple[bool, ...]], None]
    ) -> None:
        """A slider's number box: ``commit((text,), (True,))`` applies its text (the slider's
        track still applies as it is dragged)."""
        digits = int(handle.precision)
        step = float(handle.step)
        self._fields[handle._impl.uuid] = _Field(handle, 1, digits, commit, False, step)

    def start(self) -> None:
        """Send the script to every tab (and, viser replaying it, to those that connect later)."""
        if self._started:
            return
        self._started = True
        config = {"channel": self.channel._impl.uuid,
                  "fields": {u: f.size for u, f in self._fields.items()},
                  "steps": {u: f.step for u, f in self._fields.items()}}  # fmt: skip
        source = SCRIPT.replace("%CONFIG%", json.dumps(config)).replace("%MAX_TEXT%", str(MAX_TEXT))
        self.server._websock_server.queue_message(_messages.RunJavascriptMessage(source=source))

    @property
    def sizes(self) -> dict[str, int]:
        return {u: f.size for u, f in self._fields.items()}

    # -- the input filter's question --------------------------------------------------------------------
    def screen(self, uuid: str, value: Any) -> str | None:
        """For the input filter: "record" for the channel's value, checked (RefusedInputError
        otherwise); "draft" for a vector field's own update (a stepper's: the record that
        follows applies it), dropped; None for anything else (a slider's track included),
        checked as any input."""
        if uuid == self.channel._impl.uuid:
            parse_record(value, self.sizes)
            return "record"
        field = self._fields.get(uuid)
        return "draft" if field is not None and field.drafts else None

    # -- showing values -------------------------------------------------------------------------------
    def focused(self, handle: Any) -> bool:
        """Some tab has ``handle``'s field focused."""
        uuid = handle._impl.uuid
        with self._lock:
            return any(uuid in s for s in self._focus.values())

    def show(self, handle: Any, value: Any) -> None:
        """``value`` in force in ``handle``'s field: sent to every tab but those that have it
        focused (they are sent it when they commit or leave it)."""
        uuid = handle._impl.uuid
        with self._lock:
            focused = {c for c, s in self._focus.items() if uuid in s}
            if not focused:
                handle.value = value
                return
            impl = handle._impl
            new = _as(impl.value, value)
            if new == impl.value:
                return
            impl.value = new  # (viser's state: what handle.value reads and late tabs are sent)
            message = _messages.GuiUpdateMessage(uuid, {"value": new})
            if len(focused) == 1:
                message.excluded_self_client = next(iter(focused))  # type: ignore[assignment]
                self.server._websock_server.queue_message(message)
                return
            self._unsent.add(uuid)
            for c, client in self.server.get_clients().items():
                if c not in focused:
                    client._websock_connection.queue_message(
                        _messages.GuiUpdateMessage(uuid, {"value": new})
                    )

    def _restore(self, client: viser.ClientHandle, field: _Field) -> None:
        """The value in force in ``client``'s field (viser's value and the texts)."""
        impl = field.handle._impl
        value = impl.value
        conn = client._websock_connection
        conn.queue_message(_messages.GuiUpdateMessage(impl.uuid, {"value": value}))
        values = value if isinstance(value, tuple) else (value,)
        texts = [number_text(v, field.digits) for v in values]
        source = (
            "window.__qpctrlFields && window.__qpctrlFields.restore("
            f"{json.dumps(impl.uuid)}, {json.dumps(texts)});"
        )
        conn.queue_message(_messages.RunJavascriptMessage(source=source))

    # -- the records --------------------------------------------------------------------------------------
    async def _on_record(self, event: viser.GuiEvent) -> None:
        """viser's callback (in its event loop, in the order the tab sent them): the record is
        handled in our worker thread, one at a time, in that order."""
        client = event.client
        if client is None:
            return
        value = self.channel._impl.value
        self._worker.submit(self._handle, client, value).add_done_callback(_log_error)

    def _handle(self, client: viser.ClientHandle, value: str) -> None:
        try:
            record = parse_record(value, self.sizes)
        except RefusedInputError as exc:  # (the input filter checked it: not reached)
            LOG.warning(f"refused a typed-field record: {exc}")
            return
        cid = int(client.client_id)
        with self._lock:
            if record.seq <= self._last.get(cid, -1):
                return  # (an old record)
            self._last[cid] = record.seq
            if cid not in self.server.get_clients():
                return  # (the tab has gone)
        field = self._fields[record.uuid]
        self.records += 1
        if record.event == "focus":
            with self._lock:
                self._focus.setdefault(cid, set()).add(record.uuid)
            return
        try:
            if record.event in COMMITS and any(record.edited):  # (else: nothing typed)
                field.commit(record.texts, record.edited)
        finally:
            if record.event == "blur":
                self._leave(cid, record.uuid)
            self._restore(client, field)

    def _leave(self, cid: int, uuid: str) -> None:
        """``cid`` no longer has ``uuid`` focused: a value in force not sent to all is sent now."""
        with self._lock:
            self._focus.get(cid, set()).discard(uuid)
            if uuid in self._unsent and not any(uuid in s for s in self._focus.values()):
                self._unsent.discard(uuid)
                impl = self._fields[uuid].handle._impl
                self.server._websock_server.queue_message(
                    _messages.GuiUpdateMessage(uuid, {"value": impl.value})
                )

    def _disconnected(self, client: viser.ClientHandle) -> None:
        cid = int(client.client_id)
        with self._lock:
            for uuid in list(self._focus.get(cid, ())):
                self._leave(cid, uuid)
            self._focus.pop(cid, None)
            self._last.pop(cid, None)

    def close(self) -> None:
        self._worker.shutdown(wait=False, cancel_futures=True)


def _as(current: Any, value: Any) -> Any:
    """``value`` as viser keeps a field's value like ``current`` (a tuple of floats, a float)."""
    if isinstance(current, tuple):
        return tuple(float(v) for v in value)
    return type(current)(value)


def _log_error(future: Any) -> None:
    exc = future.exception()
    if exc is not None:
        LOG.error(f"a typed field's record: {exc!r}")


def texts_of(values: Sequence[float], digits: int) -> list[str]:
    """The texts a field shows for ``values``."""
    return [number_text(v, digits) for v in values]
