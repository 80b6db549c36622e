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
        name = str(content.get("name", "upload"))
        if content.get("kind") == "refused":
            size = int(content.get("size", 0))
            message = (
                f"{name}: {size / 2**20:.1f} MiB is above the {self.limit / 2**20:.0f} MiB "
                "upload limit (the browser connection's message size); gzip it "
                "(the loader reads .csv.gz) or load it with the library"
            )
            data = None
        else:
            message = None
            data = bytes(buffers[0]) if buffers else b""
        for callback in self._callbacks:
            callback(name, data, message)

    def simulate_upload(self, name: str, data: bytes) -> None:
        """Deliver a file as if picked in the browser (tests, notebooks)."""
        if len(data) > self.limit:
            self._handle(self, {"kind": "refused", "name": name, "size": len(data)}, [])
        else:
            self._handle(self, {"kind": "file", "name": name, "size": len(data)}, [data])
