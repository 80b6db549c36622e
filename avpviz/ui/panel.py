"""The panel base: an error line, guarded callbacks, drawing when first shown."""

from __future__ import annotations

import contextlib
import functools
import html
import logging
import math
import secrets
import weakref
from collections.abc import Callable

import anywidget
import ipywidgets as W
import traitlets

from avpviz.errors import AVPDataError
from avpviz.server.process import limit_comm_info, server_log

log = logging.getLogger("avpviz.ui")


def one_line(exc: BaseException, incident: str | None = None) -> str:
    """A user-facing one-line message for an exception.

    A user mistake (:class:`AVPDataError`) is its own plain sentence; anything
    else is an internal error: a short message naming the ``incident`` id
    under which :func:`log_error` logged the details on the server (no
    traceback, type or path reaches the page).
    """
    text = " ".join(str(exc).split())
    if isinstance(exc, AVPDataError):
        return text
    where = f" (error {incident}, logged on the server)" if incident else ""
    return f"Something went wrong inside the app{where}. Try again, or reload the page."


def log_error(exc: BaseException, what: str = "panel callback failed") -> str:
    """Log an internal error with its traceback to the server's log; its short id.

    The id (6 hexadecimal digits) is what the page shows, so a teacher can find
    the traceback in the server's terminal. See :func:`avpviz.server.process.server_log`.
    """
    server_log()
    incident = secrets.token_hex(3)
    log.error("[%s] %s", incident, what, exc_info=(type(exc), exc, exc.__traceback__))
    return incident


# The placeholder of a lazy panel. It asks the kernel to draw the panel once it comes
# within one screen of the visible area (IntersectionObserver, rootMargin 100 %), so the
# drawing starts before the reader gets there. Voila scrolls an inner container, and a
# root margin applies to the root only: the root is that container.
# The button is the fallback when no observer fires (or none exists).
_LAZY_JS = """
function scrollRoot(el) {
  // The outermost scrolling ancestor no taller than the window (Voila: #rendered_cells);
  // widget boxes have overflow: auto too, but they grow with their content.
  let root = null;
  for (let p = el.parentElement; p && p !== document.body; p = p.parentElement) {
    const s = getComputedStyle(p);
    if (/(auto|scroll)/.test(s.overflowY) && p.clientHeight <= window.innerHeight + 1) root = p;
  }
  return root;
}
function render({ model, el }) {
  el.classList.add("avp-lazy");
  el.style.cssText = "padding: 12px 16px; margin: 6px 0; border: 1px dashed #bbb; " +
    "background: #fafafa; color: #555; min-height: 48px;";
  const text = document.createElement("div");
  text.className = "avp-lazy-text";
  text.textContent = "Drawing this panel\u2026";
  const button = document.createElement("button");
  button.className = "avp-lazy-show jupyter-button widget-button";
  button.textContent = "Show this panel";
  button.style.display = "none";
  button.style.marginTop = "6px";
  el.append(text, button);
  let asked = false;
  const ask = (why) => { asked = true; el.dataset.asked = why; model.send({ kind: "show" }); };
  button.addEventListener("click", () => ask("button"));
  let observer = null;
  let timer = null;
  const watch = () => {
    if (!el.isConnected) { timer = setTimeout(watch, 50); return; }
    if (typeof IntersectionObserver !== "function") { ask("no observer"); return; }
    const root = scrollRoot(el);
    el.dataset.root = root ? (root.id || root.className || root.tagName) : "viewport";
    observer = new IntersectionObserver((entries) => {
      if (!asked && entries.some((e) => e.isIntersecting)) { observer.disconnect(); ask("near"); }
    }, { root, rootMargin: "100% 0px" });
    observer.observe(el);
  };
  watch();
  const fallback = setTimeout(() => { button.style.display = ""; }, 3000);
  return () => { clearTimeout(timer); clearTimeout(fallback); if (observer) observer.disconnect(); };
}
export default { render };
"""


class LazyGate(anywidget.AnyWidget):
    """Placeholder of a lazy panel (class ``avp-lazy``): 'Drawing this panel...'.

    The browser sends ``{"kind": "show"}`` when the placeholder comes within
    one screen of view, or when its 'Show this panel' button (class
    ``avp-lazy-show``, shown after 3 s) is pressed; ``on_show`` is then called
    (every time: the panel's :meth:`Panel.reveal` draws once). The element's
    ``data-asked`` says what asked (``near``, ``button``, ``no observer``) and
    ``data-root`` which scrolling container the observer watches.
    """

    _esm = _LAZY_JS

    def __init__(self, on_show: Callable[[], object], **kwargs):
        super().__init__(**kwargs)
        self._on_show = on_show
        self.on_msg(self._on_message)

    def _on_message(self, _widget, content, _buffers) -> None:
        # Anything else a client sends is ignored: a page must not be able to break it.
        if isinstance(content, dict) and content.get("kind") == "show":
            self._on_show()


class Panel(W.VBox):
    """A panel with an error line (class ``avp-error``), drawn now or when first shown.

    Callbacks wrapped with :meth:`guard` never let an exception reach the
    page: the message goes to an error line (the panel's, or one placed next
    to the control), the traceback of an internal error to the log. The line
    is cleared as soon as the same callback succeeds.

    With ``lazy=True`` the panel's controls are built at once and follow the
    state as usual, but its heavy part (charts, sweeps: :meth:`_draw`) waits
    until the browser shows the panel: a :class:`LazyGate` placeholder stands
    where the charts go, and :meth:`reveal` draws them from the state as it is
    then. Without a browser (tests, scripts) call :meth:`reveal`.
    """

    def __init__(self, state, lazy: bool = False, **kwargs):
        server_log()  # in a kernel: logs go to the server's log, not to the page
        limit_comm_info()
        refuse_client_widgets()
        self.state = state
        self.error = error_line()
        self.status = W.HTML("")
        self.status.add_class("avp-status")
        self._quiet = False
        self._lazy = bool(lazy)
        #: True once the heavy part is drawn; the redraw methods do nothing before.
        self._drawn = False
        self.gate = LazyGate(self.guard(self.reveal)) if self._lazy else None
        super().__init__(**kwargs)
        self.add_class("avp-panel")
        if self.page_name:  # ?panels=... in a link shows only the panels it names
            self.add_class(f"avp-page-{self.page_name}")
            state.observe(lambda _c: self._show_if_listed(), names="panels")
            self._show_if_listed()

    #: The panel's name in a link's ``?panels=`` list (see avpviz.ui.state.PANELS).
    page_name = ""

    def _show_if_listed(self) -> None:
        listed = getattr(self.state, "panels", ())
        self.layout.display = None if not listed or self.page_name in listed else "none"

    def _gate(self) -> list:
        """The placeholder, as a list of children ([] for a panel drawn at once)."""
        return [self.gate] if self.gate is not None else []

    def _finish(self) -> None:
        """End of a subclass's ``__init__``: draw now, unless lazy.

        Also makes this panel's error line the place where a refused client value
        of any of its controls is reported (:func:`harden_widgets`).
        """
        harden_widgets()
        for widget in _descendants(self):
            _INPUT_LINES.setdefault(widget, self.error)  # a nested panel's own line first
        if not self._lazy:
            self.reveal()

    def _draw(self) -> None:
        """Draw the heavy part from the current state (what a lazy panel defers)."""

    def reveal(self) -> Panel:
        """Draw the heavy part now if it is not drawn yet; returns the panel.

        Errors propagate (through :meth:`guard` when the browser asked), and the
        panel stays undrawn so the next request tries again.
        """
        if self._drawn:
            return self
        self._drawn = True
        try:
            self._draw()
        except BaseException:
            self._drawn = False
            raise
        if self.gate is not None:
            self.gate.layout.display = "none"
        return self

    @contextlib.contextmanager
    def _quietly(self):
        """Callbacks that check ``self._quiet`` skip their redraw inside this block."""
        self._quiet = True
        try:
            yield
        finally:
            self._quiet = False

    def show_error(self, message: str, line: W.HTML | None = None) -> None:
        show_error(line or self.error, message)

    def clear_error(self, line: W.HTML | None = None) -> None:
        clear_error(line or self.error)

    def report_error(self, exc: BaseException, line: W.HTML | None = None) -> None:
        """Show ``exc`` as one line on ``line`` (default the panel's); log an internal error."""
        target = line if line is not None else self.error
        incident = None if isinstance(exc, AVPDataError) else log_error(exc)
        show_error(target, one_line(exc, incident))
        target._avp_owner = "guard"

    def guard(self, fn: Callable, line: W.HTML | None = None) -> Callable:
        """Wrap a widget callback: errors become a one-line message on ``line``.

        ``line`` defaults to the panel's error line; on success it is cleared.
        """
        target = line if line is not None else self.error

        @functools.wraps(fn)
        def wrapper(*args, **kwargs):
            try:
                result = fn(*args, **kwargs)
            except Exception as exc:  # the UI never shows a traceback
                self.report_error(exc, target)
                return None
            # Clear what a guarded callback said on this line; a message shown by hand stays.
            if getattr(target, "_avp_owner", None) == "guard":
                clear_error(target)
            return result

        return wrapper


# --------------------------------------------------------------------------- client values

#: Longest text a client may set on a text trait [characters].
MAX_TEXT = 100_000

# The error line where a refused value of a control is reported (set by its panel).
_INPUT_LINES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _descendants(widget):
    """``widget``'s children, their children, ... (boxes), not ``widget`` itself."""
    for child in getattr(widget, "children", ()) or ():
        if isinstance(child, W.Widget):
            yield child
            yield from _descendants(child)


def _value_refusal(trait, value) -> str | None:
    """Why ``value`` from a client does not fit ``trait``, or None (it may go on)."""
    if value is None and getattr(trait, "allow_none", False):
        return None
    if isinstance(trait, traitlets.Float | traitlets.Int):
        if isinstance(value, bool) or not isinstance(value, int | float):
            return "not a number"
        if not math.isfinite(value):
            return "not a finite number"
    elif isinstance(trait, traitlets.Unicode):
        if not isinstance(value, str):
            return "not text"
        if len(value) > MAX_TEXT:
            return f"longer than {MAX_TEXT:,} characters"
    elif isinstance(trait, traitlets.Container):  # List, Tuple, ipywidgets' TypedTuple
        if not isinstance(value, list | tuple):
            return "not a list"
        if len(value) > MAX_TEXT:
            return "too many items"
        inner = list(getattr(trait, "_traits", None) or [getattr(trait, "_trait", None)])
        for i, item in enumerate(value):
            sub = inner[min(i, len(inner) - 1)] if inner else None
            why = _value_refusal(sub, item) if sub is not None else None
            if why:
                return why
    return None


def state_refusal(widget: W.Widget, state) -> str | None:
    """Why a client's update of ``widget`` is refused (one sentence), or None.

    Numbers must be finite numbers (not NaN, inf, text or true/false), text
    must be text of at most :data:`MAX_TEXT` characters, lists must hold such
    values. A value of the right kind but out of range is left to the widget
    (a slider clamps it).
    """
    # The control's own name: its description, else ``avp_label`` (set by a panel for a
    # custom widget), else its class.
    label = (
        getattr(widget, "description", "")
        or getattr(widget, "avp_label", "")
        or type(widget).__name__
    )
    if not isinstance(state, dict):
        return f"{label}: the browser sent something that is not a widget state"
    traits = widget.traits()
    for name, value in state.items():
        if name in widget.keys and name in traits:
            why = _value_refusal(traits[name], value)
            if why:
                # JSON has no NaN or infinity: Jupyter Server turns them into null.
                shown = "an empty value" if value is None else repr(value)
                shown = shown if len(shown) <= 40 else f"{shown[:37]}..."
                return f"{label}: {shown} is {why}; the value was not changed"
    return None


def harden_widgets() -> bool:
    """Check every widget update a client sends before it reaches the widget (once per process).

    The kernel websocket takes any JSON for a control's value: a NaN sent to a
    slider went through its observers into a RecursionError and a 47,909-byte
    traceback. A refused update (:func:`state_refusal`) changes nothing: the
    control is sent its kept state back, the reason is logged on the server
    and shown on the error line of the control's panel. Returns False when it
    was already installed.
    """
    original = W.Widget.set_state
    if getattr(original, "_avpviz_checked", False):
        return False

    @functools.wraps(original)
    def set_state(self, sync_data):
        why = state_refusal(self, sync_data)
        if why is None:
            return original(self, sync_data)
        log.warning("refused a client's update: %s", why)
        with contextlib.suppress(Exception):
            self.send_state([k for k in sync_data if k in self.keys])  # the kept value
        line = _INPUT_LINES.get(self)
        if line is not None:
            show_error(line, why)
        return None

    set_state._avpviz_checked = True  # type: ignore[attr-defined]  # marks the patch
    W.Widget.set_state = set_state  # the guard, on purpose
    _log_widget_errors()
    return True


_REFUSING: dict = {}


def refuse_client_widgets() -> bool:
    """Widgets a browser asks to create (``comm_open`` to ``jupyter.widget``) are refused.

    Every widget of the app is made here; the page's widget manager only
    opens its control channel (``jupyter.widget.control``), left alone. A
    script on the websocket could otherwise fill a kernel with client-made
    widgets (3,000 of them added 100 MB to one kernel), and one opened
    without the protocol's version metadata answered with a traceback. The
    refused comm is closed; the server's log says so. Returns False outside
    a kernel, or when already done for this kernel's comm manager.
    """
    try:
        import comm
    except ImportError:  # pragma: no cover - ipywidgets 8 depends on it
        return False
    manager = comm.get_comm_manager()
    if manager is None or _REFUSING.get("manager") is manager:
        return False
    if type(manager).__module__.startswith("comm"):  # the no-kernel default
        return False

    def refuse(opened, msg) -> None:
        log.warning("refused a widget the browser asked to create (comm %s)", opened.comm_id)
        with contextlib.suppress(Exception):
            opened.close()

    manager.register_target("jupyter.widget", refuse)
    _REFUSING["manager"] = manager
    return True


def _undecorated(method):
    """The function ipywidgets' ``_show_traceback`` decorator wraps (or ``method``)."""
    for cell in getattr(method, "__closure__", None) or ():
        if callable(cell.cell_contents):
            return cell.cell_contents
    return method


def _log_widget_errors() -> None:
    """Errors in widget messages and callbacks: logged on the server, a sentence on the page.

    ipywidgets hands them to IPython's ``showtraceback``, which sends the
    traceback (install paths included) to the browser as an ``error`` message:
    a malformed message (a widget ``comm_msg`` without ``method``) was enough.
    """
    handle = _undecorated(W.Widget._handle_msg)

    def _handle_msg(self, msg):
        try:
            return handle(self, msg)
        except Exception as exc:
            incident = log_error(exc, f"message to {type(self).__name__} failed")
            line = _INPUT_LINES.get(self)
            if line is not None:
                show_error(line, one_line(exc, incident))
            return None

    W.Widget._handle_msg = _handle_msg  # the guard, on purpose

    def call(self, *args, **kwargs):
        value = None
        for callback in self.callbacks:
            try:
                local_value = callback(*args, **kwargs)
            except Exception as exc:
                log_error(exc, f"widget callback {getattr(callback, '__name__', '?')} failed")
            else:
                value = local_value if local_value is not None else value
        return value

    W.CallbackDispatcher.__call__ = call  # the guard, on purpose


def error_line() -> W.HTML:
    """A hidden error line (class ``avp-error``), shown by :func:`show_error`."""
    line = W.HTML("", layout=W.Layout(display="none"))
    line.add_class("avp-error")
    return line


def show_error(line: W.HTML, message: str) -> None:
    line._avp_owner = None
    line.value = f'<div class="avp-error-text" role="alert">{html.escape(message)}</div>'
    line.layout.display = None


def clear_error(line: W.HTML) -> None:
    line.value = ""
    line.layout.display = "none"


# Before any widget exists: a widget's comm keeps the message handler it had when created.
harden_widgets()
