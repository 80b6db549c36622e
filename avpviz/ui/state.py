"""The app's shared state: what is loaded, what is trained, what is selected."""

from __future__ import annotations

import math
import os
import urllib.parse

import traitlets

from avpviz import vehicle
from avpviz.dataset import Dataset, bundled_dataset
from avpviz.errors import AVPDataError

#: Query-string keys the page reads on load (and writes into its share link).
URL_KEYS = ("model", "cv", "features", "drop", "T", "margin")
DEFAULT_MARGIN = (0.4, 0.5)


class AppState(traitlets.HasTraits):
    """State shared by the panels; each panel observes the traits it shows.

    ``dataset`` is replaced (never mutated) only after a file loaded
    successfully, so a bad upload leaves the data in use untouched.
    ``results`` maps a label (e.g. ``"paper/stratified"``) to an
    :class:`avpviz.CVResult` of the data now loaded; results of other
    data are kept aside by dataset fingerprint and come back with that data.
    ``current`` is the ``(label, model key)`` every panel shows, ``compare`` an
    optional second one; ``threshold`` [-] and ``margin`` (lo, hi) [-] are the
    operating point.
    """

    dataset = traitlets.Instance(Dataset, args=())
    dataset_label = traitlets.Unicode("")
    results = traitlets.Dict()
    params = traitlets.Instance(vehicle.VehicleParams)
    convention = traitlets.Unicode("textbook")
    threshold = traitlets.Float(0.5)
    margin = traitlets.Tuple(traitlets.Float(), traitlets.Float(), default_value=DEFAULT_MARGIN)
    current = traitlets.Any(None, allow_none=True)
    compare = traitlets.Any(None, allow_none=True)
    #: (model, features, cv) a link asked for that is not trained here.
    requested = traitlets.Any(None, allow_none=True)
    #: Counts links applied: charts built before then are rebuilt (a chart widget
    #: takes its params from its spec when the browser draws it, so a param set
    #: before that is lost).
    url_applied = traitlets.Int(0)
    #: What happened to earlier results on the last dataset change (plain text).
    results_note = traitlets.Unicode("")

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        # fingerprint -> (results, current, compare) of data not loaded now
        self._kept: dict[str, tuple] = {}
        self._fingerprint = self.dataset.fingerprint() if len(self.dataset) else ""

    @traitlets.default("params")
    def _default_params(self):
        return vehicle.QCAR_PAPER

    @traitlets.observe("results")
    def _follow_results(self, change) -> None:
        # The current model stays while it exists; otherwise the best one takes over.
        from avpviz.ui.labels import best_model

        if self.current is None or self.current[0] not in self.results:
            self.current = best_model(self.results)
        if self.compare is not None and self.compare[0] not in self.results:
            self.compare = None

    @classmethod
    def default(cls, with_results: bool = True) -> AppState:
        """The bundled simulated dataset, with shipped results when present."""
        state = cls(dataset=bundled_dataset(), dataset_label="bundled simulated QCar data")
        if with_results:
            state.load_shipped_results()
        return state

    def load_shipped_results(self) -> None:
        """Add the precomputed results for the bundled data (if they match it)."""
        from avpviz import store

        # Only results computed on exactly this data (its fingerprint) are offered.
        shipped = store.shipped_results(fingerprint=self._fingerprint) if self._fingerprint else {}
        if shipped:
            self.results = {**shipped, **self.results}

    def add_result(self, label: str, result) -> None:
        self.results = {**self.results, label: result}

    def set_dataset(self, dataset: Dataset, label: str) -> None:
        """Swap in a new dataset; results are kept by fingerprint and restored with their data."""
        old_fp, new_fp = self._fingerprint, dataset.fingerprint() if len(dataset) else ""
        if self.results and old_fp:
            self._kept[old_fp] = (dict(self.results), self.current, self.compare)
        restored, current, compare = (
            self._kept.get(new_fp, ({}, None, None)) if new_fp else ({}, None, None)
        )
        n_old = sum(len(r.models) for r in self.results.values())
        if restored:
            note = (
                f"{sum(len(r.models) for r in restored.values())} model results (trained or "
                "precomputed) for this exact data came back."
            )
        elif n_old:
            note = (
                f"The {n_old} model results (trained or precomputed) belong to the previous "
                "data and are kept aside: they come back if that data is loaded again. Train "
                "again for the data now loaded."
            )
        else:
            note = ""
        self._fingerprint = new_fp
        self.results_note = note
        self.dataset_label = label
        self.dataset = dataset
        self.current = current if current and current[0] in restored else None
        self.compare = compare if compare and compare[0] in restored else None
        self.results = restored

    # ------------------------------------------------------------------ URL state

    def query(self) -> str:
        """The query string of the current state (``model``, ``cv``, ``features``, ``T``, ``margin``)."""
        out: dict[str, str] = {}
        if self.current and self.current[0] in self.results:
            label, key = self.current
            result = self.results[label]
            out.update(model=key, cv=result.scheme, features=result.feature_set)
            if getattr(result, "drop_columns", ()):
                out["drop"] = ",".join(result.drop_columns)
        out["T"] = f"{self.threshold:.3f}"
        out["margin"] = f"{self.margin[0]:g},{self.margin[1]:g}"
        return urllib.parse.urlencode(out, safe=",")

    def apply_query(self, query: str | None) -> list[str]:
        """Set the state from a query string; returns plain messages for bad values.

        Unknown keys are ignored; a bad or unknown value keeps the default and
        adds a message naming it.
        """
        from avpviz import (
            catalog,  # the registry, without scikit-learn
            evaluate,
            features,
        )
        from avpviz.ui.labels import result_label

        q = urllib.parse.parse_qs((query or "").lstrip("?"), keep_blank_values=True)
        get = {k: v[-1] for k, v in q.items() if k in URL_KEYS}
        messages = []
        cv = get.get("cv")
        if cv is not None and cv not in evaluate.CV_SCHEMES:
            messages.append(f"cv={cv!r} is not a CV scheme ({', '.join(evaluate.CV_SCHEMES)}).")
            cv = None
        fs = get.get("features")
        if fs is not None and fs not in features.FEATURE_SETS:
            messages.append(
                f"features={fs!r} is not a feature set ({', '.join(features.FEATURE_SETS)})."
            )
            fs = None
        drop: tuple[str, ...] = ()
        if get.get("drop"):
            try:
                drop = features.parse_drop_columns(get["drop"])
            except AVPDataError as exc:
                messages.append(f"drop={get['drop']!r}: {exc}")
        key = get.get("model")
        if key is not None and key not in catalog.MODELS:
            messages.append(f"model={key!r} is not a model key ({', '.join(catalog.MODELS)}).")
            key = None
        if key is not None or cv is not None or fs is not None:
            cur = self.current
            cur_result = self.results.get(cur[0]) if cur else None
            key = key or (cur[1] if cur else "nb")
            cv = cv or (cur_result.scheme if cur_result else "stratified")
            fs = fs or (cur_result.feature_set if cur_result else "paper")
            label = result_label(fs, cv, True, drop)
            if label in self.results and key in self.results[label].scores:
                self.current = (label, key)
            else:
                without = f" without {', '.join(drop)}" if drop else ""
                messages.append(
                    f"{catalog.MODELS[key].name} with {fs} features{without} under {cv} CV is not "
                    "trained on the data loaded here yet: train it in panel 3 (its settings are "
                    "chosen)."
                )
                self.requested = (key, fs, cv, drop)
        if "T" in get:
            try:
                t = float(get["T"])
                if not (math.isfinite(t) and 0.0 <= t <= 1.0):
                    raise ValueError
                self.threshold = t
            except ValueError:
                messages.append(f"T={get['T']!r} is not a number from 0 to 1.")
        if "margin" in get:
            try:
                lo, hi = (float(x) for x in get["margin"].split(","))
                if not (0.0 <= lo <= hi <= 1.0):
                    raise ValueError
                self.margin = (lo, hi)
            except ValueError:
                messages.append(
                    f"margin={get['margin']!r} is not two numbers lo,hi with 0 <= lo <= hi <= 1."
                )
        return messages


def page_query(wait: bool = True) -> str:
    """The page's query string as Voila passes it to the kernel (``QUERY_STRING``).

    With a preheated kernel the notebook runs before any request: Voila's
    ``get_query_string`` waits for the request (and returns at once otherwise).
    Outside Voila this is ``""``.
    """
    if wait and os.environ.get("VOILA_PREHEAT", "False") != "False":
        try:
            from voila.utils import get_query_string

            return get_query_string() or ""
        except Exception:  # not under Voila after all: no query
            return os.environ.get("QUERY_STRING", "")
    return os.environ.get("QUERY_STRING", "")
