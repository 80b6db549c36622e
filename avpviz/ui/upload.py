"""A file picker that refuses files above the websocket limit in the browser.

``ipywidgets.FileUpload`` sends a whole file in one websocket message, and
Tornado drops messages above 10 MiB without a word. This widget checks the
size in the browser first and sends only files that fit; a refused file
comes back as a message the panel shows.
"""

from __future__ import annotations

import anywidget
import traitlets

#: Largest upload [bytes]: below Tornado's default 10 MiB websocket message
#: limit (Voila, Jupyter Server, Binder), with room for the message envelope.
#: The real normal AVP file is 4.5 MB; gzip a larger log first.
UPLOAD_LIMIT = 8 * 2**20


#: Most bytes one page's kernel accepts in uploads over its life [bytes]: ten files
#: at the limit. Each upload stays in the kernel (its dataset, earlier datasets'
#: results); without a bound 25 uploads of 7.9 MB added 314 MB to one kernel and
#: took memory from every other page. A reloaded page has a new kernel.
UPLOAD_BUDGET = 10 * UPLOAD_LIMIT

# Bytes accepted so far in this process (one kernel serves one page).
_BUDGET = {"received": 0}


def too_large(name: str, size: float) -> str:
    """The message for a file above :data:`UPLOAD_LIMIT` (``size`` [bytes])."""
    return (
        f"{name}: {size / 2**20:.1f} MiB is above the {UPLOAD_LIMIT / 2**20:.0f} MiB "
        "upload limit (the browser connection's message size); gzip it "
        "(the loader reads .csv.gz) or load it with the library"
    )


def refusal(name: str, size: int) -> str | None:
    """Why an upload of ``size`` bytes that arrived is refused here, or None (accepted)."""
    if size > UPLOAD_LIMIT:
        return too_large(name, size)
    if _BUDGET["received"] + size > UPLOAD_BUDGET:
        return (
            f"{name}: this page has received {_BUDGET['received'] / 2**20:.0f} MiB of "
            f"uploads, its limit is {UPLOAD_BUDGET / 2**20:.0f} MiB: reload the page to "
            "start again with a fresh session"
        )
    return None


class Uploader(anywidget.AnyWidget):
    """Pick one or more CSV files; each arrives via :meth:`on_file`."""

    _esm = """
    function render({ model, el }) {
      const input = document.createElement("input");
      input.type = "file";
      input.multiple = true;
      input.accept = model.get("accept");
      el.classList.add("avp-uploader");
      el.appendChild(input);
      input.addEventListener("change", async () => {
        const limit = model.get("limit");
        for (const file of input.files) {
          if (file.size > limit) {
            model.send({ kind: "refused", name: file.name, size: file.size });
            continue;
          }
          const buffer = await file.arrayBuffer();
          // send(content, callbacks, buffers): the bytes travel as a binary buffer
          model.send({ kind: "file", name: file.name, size: file.size }, undefined, [buffer]);
        }
        input.value = "";
      });
    }
    export default { render };
    """
    limit = traitlets.Int(UPLOAD_LIMIT).tag(sync=True)
    accept = traitlets.Unicode(".csv,.gz,.txt,text/csv").tag(sync=True)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self._callbacks = []
        self.on_msg(self._handle)

    def on_file(self, callback) -> None:
        """``callback(name, data: bytes | None, refused_message: str | None)``."""
        self._callbacks.append(callback)

    def _handle(self, _widget, content, buffers) -> None:
        # What the browser says (name, size, even ``limit``, a synced trait) is the
        # client's word: the bytes that arrived are checked here against this module's
        # limits.
        content = content if isinstance(content, dict) else {}
        name = " ".join(str(content.get("name", "upload"))[:200].split()) or "upload"
        data: bytes | None = bytes(buffers[0]) if buffers else b""
        message: str | None
        if content.get("kind") == "refused":
            size = content.get("size", 0)
            size = float(size) if isinstance(size, int | float) and size == size else 0.0
            message = too_large(name, size)
            data = None
        elif content.get("kind") != "file":
            return  # nothing this widget asked for: ignored
        else:
            message = refusal(name, len(data or b""))
            if message is None:
                _BUDGET["received"] += len(data or b"")
            else:
                data = None
        for callback in self._callbacks:
            callback(name, data, message)

    def simulate_upload(self, name: str, data: bytes) -> None:
        """Deliver a file as if picked in the browser (tests, notebooks)."""
        if len(data) > UPLOAD_LIMIT:
            self._handle(self, {"kind": "refused", "name": name, "size": len(data)}, [])
        else:
            self._handle(self, {"kind": "file", "name": name, "size": len(data)}, [data])
