"""Shareable state: read it from the page's URL on load, write it back, copy a link.

The kernel knows the query string (Voila's ``QUERY_STRING``) but not the page's
address; the browser knows the address. So the link is put together in the
browser: :class:`UrlSync` keeps the address bar's query equal to the state
(``history.replaceState``, so a plain reload restores it) and its "Copy link"
button (class ``avp-share``) shows the whole link in ``avp-share-url``.
"""

from __future__ import annotations

import html

import anywidget
import ipywidgets as W
import traitlets

from avpviz.ui.panel import Panel
from avpviz.ui.state import page_query
from avpviz.ui.style import STYLE


class UrlSync(anywidget.AnyWidget):
    """Mirror ``query`` into the address bar; a button that shows and copies the link."""

    _esm = """
    function render({ model, el }) {
      const button = document.createElement("button");
      button.className = "avp-share jupyter-button widget-button";
      button.textContent = "Copy link";
      const url = document.createElement("input");
      url.className = "avp-share-url";
      url.readOnly = true;
      url.style.width = "min(640px, 90%)";
      url.style.marginLeft = "8px";
      url.placeholder = "the link to this state appears here";
      const said = document.createElement("span");
      said.style.marginLeft = "6px";
      el.append(button, url, said);
      const link = () => {
        const u = new URL(window.location.href);
        u.search = model.get("query");
        u.hash = "";
        return u.toString();
      };
      let timer = null;
      const mirror = () => {
        const q = model.get("query");
        if (q && model.get("mirror")) {
          try { history.replaceState(history.state, "", "?" + q); } catch (e) { /* sandboxed */ }
        }
        if (url.value) url.value = link();
      };
      // ?panels=...: hide each unlisted panel's cell and the cells back to its heading
      // (cells in page order: Voila's templates nest them differently).
      // A panel's cell may not be in the page yet (Voila renders cells as they run):
      // those are looked for again every 250 ms, for up to 60 s.
      let retry = null;
      const hideCells = (tries = 0) => {
        clearTimeout(retry);
        const cells = [...document.querySelectorAll(".jp-Cell, .cell")];
        let missing = 0;
        for (const name of model.get("hide")) {
          const panel = document.querySelector(".avp-page-" + name);
          const at = panel ? cells.findIndex((c) => c.contains(panel)) : -1;
          if (at < 0) { missing += 1; continue; }
          const hide = (c) => { c.style.display = "none"; c.classList.add("avp-hidden-cell"); };
          hide(cells[at]);
          for (let i = at - 1; i >= 0; i--) {
            if (cells[i].querySelector(".avp-panel")) break;
            hide(cells[i]);
            if (cells[i].querySelector("h2")) break;
          }
        }
        if (missing && tries < 240) retry = setTimeout(() => hideCells(tries + 1), 250);
      };
      model.on("change:hide", () => hideCells());
      hideCells();
      // Once the slider rests: browsers throttle frequent history updates.
      model.on("change:query", () => { clearTimeout(timer); timer = setTimeout(mirror, 250); });
      mirror();
      button.addEventListener("click", async () => {
        url.value = link();
        url.select();
        try {
          await navigator.clipboard.writeText(url.value);
          said.textContent = "copied";
        } catch (e) {
          said.textContent = "selected: press Ctrl+C to copy";
        }
      });
    }
    export default { render };
    """
    query = traitlets.Unicode("").tag(sync=True)
    mirror = traitlets.Bool(True).tag(sync=True)
    #: Page names of the panels a link left out (their cells are hidden).
    hide = traitlets.List(traitlets.Unicode()).tag(sync=True)


class ShareBar(Panel):
    """Copy a link to the current state; says what a link asked for that could not be had.

    CSS classes: ``avp-share`` (button), ``avp-share-url`` (the link),
    ``avp-url-message`` (what a bad link value was replaced by).
    """

    def __init__(self, state, **kwargs):
        super().__init__(state, **kwargs)
        self.remove_class("avp-panel")  # not one of the numbered steps
        self.add_class("avp-sharebar")
        self.sync = UrlSync(query=state.query())
        self.messages: list[str] = []
        self.message = W.HTML()
        self.message.add_class("avp-url-message")
        state.observe(
            self.guard(lambda _c: self._update()),
            names=[
                "current",
                "compare",
                "threshold",
                "margin",
                "results",
                "cost",
                "target_far",
                "kofn",
                "model_range",
                "panels",
                "data_request",
            ],
        )
        self.children = [
            STYLE,
            W.HTML(
                "<small>The link holds every setting that changes a number below: the model "
                "and its features, CV scheme and ArmDisarm, the compared model, T, the margin, "
                "the cost and target FP rate, k of n and the model panel's range. Send it to "
                "open the same page.</small>"
            ),
            self.sync,
            self.message,
            self.error,
        ]

    def _update(self) -> None:
        from avpviz.ui.state import PANELS

        self.sync.query = self.state.query()
        listed = self.state.panels
        self.sync.hide = [p for p in PANELS if listed and p not in listed]

    def read_url(self, query: str | None = None) -> None:
        """Apply the page's query string (or ``query``); show what was wrong with it.

        The messages stay in :attr:`messages`.
        """
        query = page_query() if query is None else query
        messages = self.state.apply_query(query)
        self.messages = messages
        if query.strip("?"):
            self.state.url_applied += 1
        self.message.value = (
            '<div class="avp-warn">From the link: '
            + " ".join(html.escape(m) for m in messages)
            + " Defaults are shown instead.</div>"
            if messages
            else ""
        )
        self._update()
