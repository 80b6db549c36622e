"""One sentence above the threshold: which setup the page shows, and one click to change it."""

from __future__ import annotations

import html

import ipywidgets as W

from avpviz.ui.labels import model_name, result_label, scheme_label
from avpviz.ui.state import PAPER_SETUP


def setup_sentence(results: dict, current) -> str:
    """Plain text: the model, features and CV scheme shown, and whether it is the paper's setup."""
    if not current or current[0] not in results:
        return "No model yet: train one in panel 3."
    label, key = current
    result = results[label]
    armed = "" if result.include_armed else ", without ArmDisarm"
    what = (
        f"{model_name(key)} on the {result.feature_set} features under "
        f"{scheme_label(result.scheme)}{armed}"
    )
    if tuple(current) == PAPER_SETUP:
        return f"This is the paper's setup: {what}, its best classifier in its Experiment 3."
    return f"This is not the paper's setup: {what}."


class SetupLine(W.VBox):
    """The sentence (class ``avp-setup``) and its one-click switches.

    ``avp-setup-runs``: the same model and features with runs held out;
    ``avp-setup-paper``: back to the paper's setup. A switch whose result is not
    trained on the data loaded here is hidden.
    """

    def __init__(self, state):
        self._state = state
        self.text = W.HTML()
        self.text.add_class("avp-setup")
        self.runs = W.Button(description="Same model, runs held out", layout=W.Layout(width="auto"))
        self.runs.add_class("avp-setup-runs")
        self.paper = W.Button(
            description="Back to the paper's setup", layout=W.Layout(width="auto")
        )
        self.paper.add_class("avp-setup-paper")
        self.runs.on_click(lambda _b: self._go(self._runs_choice()))
        self.paper.on_click(lambda _b: self._go(PAPER_SETUP))
        super().__init__([self.text, W.HBox([self.runs, self.paper])])
        state.observe(lambda _c: self.refresh(), names=["results", "current"])
        self.refresh()

    def _runs_choice(self):
        current, results = self._state.current, self._state.results
        if not current or current[0] not in results:
            return None
        r = results[current[0]]
        return (result_label(r.feature_set, "runs", r.include_armed), current[1])

    def _available(self, choice) -> bool:
        results = self._state.results
        return bool(choice) and choice[0] in results and choice[1] in results[choice[0]].scores

    def _go(self, choice) -> None:
        if self._available(choice):
            self._state.current = tuple(choice)

    def refresh(self) -> None:
        state = self._state
        self.text.value = f"<b>{html.escape(setup_sentence(state.results, state.current))}</b>"
        runs = self._runs_choice()
        show_runs = self._available(runs) and tuple(runs) != tuple(state.current or ())
        self.runs.layout.display = None if show_runs else "none"
        at_paper = tuple(state.current or ()) == PAPER_SETUP
        self.paper.layout.display = (
            None if self._available(PAPER_SETUP) and not at_paper else "none"
        )
