"""The model menu every panel that shows a model holds, bound to the app state."""

from __future__ import annotations

import html

import ipywidgets as W

from avpviz.ui.labels import model_name, model_options, scheme_label


def shown_model_html(results: dict, choice) -> str:
    """One line saying which model, feature set and CV scheme a panel shows, and whence."""
    if not choice or choice[0] not in results:
        return "<i>No model yet: train one in panel 3.</i>"
    label, key = choice
    result = results[label]
    origin = (
        "precomputed (shipped or cached results)"
        if result.cached.get(key)
        else "trained in this session"
    )
    armed = "" if result.include_armed else ", without ArmDisarm"
    return (
        f"Showing <b>{html.escape(model_name(key))}</b> · {html.escape(result.feature_set)} "
        f"features · {html.escape(scheme_label(result.scheme))}{armed} <small>({origin}; "
        "choosing another model in any panel changes them all)</small>"
    )


class ModelChooser(W.VBox):
    """A model dropdown bound to one trait of the app state (``current`` or ``compare``).

    Every panel that shows a model holds one; choosing in any of them sets the
    state, and every chooser follows. Shows the choice in a line with CSS class
    ``avp-current-model``.
    """

    def __init__(self, state, css: str, trait: str = "current", allow_none: bool = False):
        self._state = state
        self._trait = trait
        self._allow_none = allow_none
        self.dropdown = W.Dropdown(description="Model", layout=W.Layout(width="min(560px, 100%)"))
        self.dropdown.add_class(css)
        self.line = W.HTML()
        if trait == "current":
            self.line.add_class("avp-current-model")
        super().__init__([self.dropdown, self.line])
        self._syncing = False
        self.dropdown.observe(self._on_pick, names="value")
        state.observe(lambda _c: self.refresh(), names=["results", trait])
        self.refresh()

    @property
    def value(self):
        return getattr(self._state, self._trait)

    def refresh(self) -> None:
        options: list = model_options(self._state.results)
        if self._allow_none:  # "" not None: a Dropdown shows None as a blank box
            options = [("(none)", ""), *options]
        want = getattr(self._state, self._trait) or ""
        values = [v for _, v in options]
        self._syncing = True
        try:
            self.dropdown.options = options
            self.dropdown.value = want if want in values else (values[0] if values else None)
        finally:
            self._syncing = False
        if self._trait == "current":
            self.line.value = shown_model_html(self._state.results, self.dropdown.value)

    def _on_pick(self, change) -> None:
        if not self._syncing:
            setattr(self._state, self._trait, change["new"] or None)
