"""The app's shared state: what is loaded, what is trained, what is selected."""

from __future__ import annotations

import math
import os
import re
import urllib.parse

import traitlets

from avpviz import vehicle
from avpviz.dataset import Dataset, bundled_dataset
from avpviz.errors import AVPDataError

#: Query-string keys the page reads on load (and writes into its share link).
URL_KEYS = (
    "model",
    "cv",
    "features",
    "drop",
    "armed",
    "compare",
    "T",
    "margin",
    "cost",
    "far",
    "kofn",
    "range",
    "panels",
    "data",
)
#: The panels a link can show (``?panels=data,train,threshold``), in page order.
PANELS = ("data", "model", "train", "threshold", "replay", "export")
#: What ``?data=`` can ask for: the bundled simulated files or the real AVP files.
DATA_SOURCES = ("bundled", "real")
DEFAULT_MARGIN = (0.4, 0.5)
DEFAULT_COST = 1.0
DEFAULT_FAR = 0.01
#: The paper's setup (its Experiment 3): Random Forest, its best classifier, on its
#: logged columns under its stratified 5-fold CV. The page opens on it when present.
PAPER_SETUP = ("paper/stratified", "rf")


def opening_model(results: dict) -> tuple[str, str] | None:
    """:data:`PAPER_SETUP` when ``results`` hold it, else None."""
    label, key = PAPER_SETUP
    return PAPER_SETUP if label in results and key in results[label].scores else None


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
    #: Inputs of the threshold choices: the cost of a FP (a FN costs 1) and a target FP rate.
    cost = traitlets.Float(DEFAULT_COST)
    target_far = traitlets.Float(DEFAULT_FAR)
    #: The replay's alarm rule: k of the last n samples above T.
    kofn = traitlets.Tuple(traitlets.Int(), traitlets.Int(), default_value=(1, 1))
    #: The behaviour model's view, ``subset:lo-hi`` ("" until the panel places it).
    model_range = traitlets.Unicode("")
    #: The panels a link asked for (empty: all).
    panels = traitlets.Tuple()
    #: The data a link asked for ("bundled", "real"; "" when it asked for none).
    data_request = traitlets.Unicode("")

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
            self.current = opening_model(self.results) or best_model(self.results)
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
        """The query string of every setting that changes a number on the page.

        ``model``, ``features``, ``cv`` (and ``armed=0`` without ArmDisarm) name the
        result shown; ``compare`` the second one (``key:label``); ``T``, ``margin``;
        ``cost`` and ``far`` (the threshold choices' inputs) and ``kofn`` when not
        their defaults; ``range`` (the behaviour model's ``subset:lo-hi``);
        ``panels`` and ``data`` as the link that opened the page gave them.
        """
        out: dict[str, str] = {}
        if self.current and self.current[0] in self.results:
            label, key = self.current
            result = self.results[label]
            out.update(model=key, cv=result.scheme, features=result.feature_set)
            if getattr(result, "drop_columns", ()):
                out["drop"] = ",".join(result.drop_columns)
            if not result.include_armed:
                out["armed"] = "0"
        if self.compare and self.compare[0] in self.results:
            out["compare"] = f"{self.compare[1]}:{self.compare[0]}"
        out["T"] = _exact(self.threshold)  # a rounded T is another operating point
        out["margin"] = f"{_exact(self.margin[0])},{_exact(self.margin[1])}"
        if self.cost != DEFAULT_COST:
            out["cost"] = _exact(self.cost)
        if self.target_far != DEFAULT_FAR:
            out["far"] = _exact(self.target_far)
        if tuple(self.kofn) != (1, 1):
            out["kofn"] = f"{self.kofn[0]},{self.kofn[1]}"
        if self.model_range:
            out["range"] = self.model_range
        if self.panels:
            out["panels"] = ",".join(self.panels)
        if self.data_request:
            out["data"] = self.data_request
        return urllib.parse.urlencode(out, safe=",:/")

    def apply_query(self, query: str | None) -> list[str]:
        """Set the state from a query string; returns plain messages for bad values.

        Unknown keys are ignored; a bad or unknown value keeps the default and
        adds a message naming it.
        """
        q = urllib.parse.parse_qs((query or "").lstrip("?"), keep_blank_values=True)
        get = {k: v[-1] for k, v in q.items() if k in URL_KEYS}
        messages: list[str] = []
        # The page's layout and data first: a data change resets what is shown.
        messages += self._apply_layout(get)
        messages += self._apply_model(get)
        messages += self._apply_compare(get)
        messages += self._apply_numbers(get)
        return messages

    def _apply_layout(self, get: dict) -> list[str]:
        messages = []
        if "panels" in get:
            names = [p.strip() for p in get["panels"].split(",") if p.strip()]
            bad = [p for p in names if p not in PANELS]
            if bad or not names:
                messages.append(
                    f"panels={get['panels']!r} names no panel list ({', '.join(PANELS)})."
                )
            else:
                self.panels = tuple(names)
        if "data" in get:
            if get["data"] in DATA_SOURCES:
                self.data_request = get["data"]
            else:
                messages.append(f"data={get['data']!r} is not {' or '.join(DATA_SOURCES)}.")
        return messages

    def _apply_model(self, get: dict) -> list[str]:
        from avpviz import (
            catalog,  # the registry, without scikit-learn
            evaluate,
            features,
        )
        from avpviz.ui.labels import result_label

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
        armed = get.get("armed")
        if armed is not None and armed not in ("0", "1"):
            messages.append(f"armed={armed!r} is not 0 (without ArmDisarm) or 1.")
            armed = None
        if key is None and cv is None and fs is None and armed is None and not drop:
            return messages
        cur = self.current
        cur_result = self.results.get(cur[0]) if cur else None
        key = key or (cur[1] if cur else "rf")
        cv = cv or (cur_result.scheme if cur_result else "stratified")
        fs = fs or (cur_result.feature_set if cur_result else "paper")
        with_armed = armed != "0" if armed is not None else True
        label = result_label(fs, cv, with_armed, drop)
        if label in self.results and key in self.results[label].scores:
            self.current = (label, key)
        else:
            armed_text = "" if with_armed else " without ArmDisarm"
            if drop:
                armed_text += f" without {', '.join(drop)}"
            messages.append(
                f"{catalog.MODELS[key].name} with {fs} features under {cv} CV{armed_text} is "
                "not trained on the data loaded here yet: train it in panel 3 (its settings "
                "are chosen)."
            )
            self.requested = (key, fs, cv, drop, with_armed)
        return messages

    def _apply_compare(self, get: dict) -> list[str]:
        if "compare" not in get:
            return []
        key, _, label = get["compare"].partition(":")
        if label in self.results and key in self.results[label].scores:
            self.compare = (label, key)
            return []
        return [f"compare={get['compare']!r} is not a result of the data loaded here."]

    def _apply_scalars(self, get: dict, which) -> list[str]:
        """Set each link number of ``which`` that is in range; a sentence for each that is not."""
        messages = []
        for key, trait, lo, hi, words in which:
            if key in get:
                x = _number(get[key])
                if x is not None and lo <= x <= hi:
                    setattr(self, trait, x)
                else:
                    messages.append(f"{key}={get[key]!r} is not {words}.")
        return messages

    def _apply_numbers(self, get: dict) -> list[str]:
        messages = self._apply_scalars(get, _SCALARS[:1])
        if "margin" in get:
            lo_hi = [_number(x) for x in get["margin"].split(",")]
            if len(lo_hi) == 2 and None not in lo_hi and 0.0 <= lo_hi[0] <= lo_hi[1] <= 1.0:  # type: ignore[operator]
                self.margin = (lo_hi[0], lo_hi[1])
            else:
                messages.append(
                    f"margin={get['margin']!r} is not two numbers lo,hi with 0 <= lo <= hi <= 1."
                )
        messages += self._apply_scalars(get, _SCALARS[1:])
        if "kofn" in get:
            try:
                k, n = (int(x) for x in get["kofn"].split(","))
                if not 1 <= k <= n <= 100:
                    raise ValueError
                self.kofn = (k, n)
            except ValueError:
                messages.append(f"kofn={get['kofn']!r} is not k,n with 1 <= k <= n <= 100.")
        if "range" in get:
            if _RANGE.fullmatch(get["range"]):
                self.model_range = get["range"]
            else:
                messages.append(
                    f"range={get['range']!r} is not subset:lo-hi (e.g. sim-normal:0-200)."
                )
        return messages


_RANGE = re.compile(r"[^:]+:\d+-\d+")


def _exact(x: float) -> str:
    """The shortest text that reads back as the same float (``0.3``, ``0.53551``)."""
    return repr(float(x))


#: Link numbers set as they are when in range: (key, trait, lo, hi, what a good value is).
_SCALARS = (
    ("T", "threshold", 0.0, 1.0, "a number from 0 to 1"),
    ("cost", "cost", 0.0, math.inf, "a number of 0 or more"),
    ("far", "target_far", 0.0, 1.0, "a number from 0 to 1"),
)


def _number(text: str) -> float | None:
    """A finite float, or None."""
    try:
        x = float(text)
    except ValueError:
        return None
    return x if math.isfinite(x) else None


def page_query(wait: bool = True) -> str:
    """The page's query string as Voila passes it to the kernel (``QUERY_STRING``).

    With a preheated kernel the notebook runs before any request: it waits for the
    request (:func:`_wait_for_request`; at once otherwise). Outside Voila this is ``""``.
    """
    if wait and os.environ.get("VOILA_PREHEAT", "False") != "False":
        try:
            _wait_for_request()
        except Exception:  # not under Voila after all: no query
            pass
    return os.environ.get("QUERY_STRING", "")


def _wait_for_request() -> None:
    """Voila's ``voila.utils.wait_for_request`` (0.5): wait for the page that takes this
    preheated kernel, then set its request's variables (``QUERY_STRING``, ...).

    The same websocket exchange without importing ``voila``: its package imports Jupyter
    Server, about 0.5 s of CPU and 17 MB in every preheated kernel.
    """
    import asyncio
    import json
    import threading
    import warnings

    import websockets

    protocol = os.environ.get("VOILA_WS_PROTOCOL", "ws")
    ip = os.environ.get("VOILA_APP_IP", "127.0.0.1")
    port = os.environ.get("VOILA_APP_PORT", "8866")
    base = os.environ.get("VOILA_WS_BASE_URL", os.environ.get("VOILA_SERVER_URL", "/"))
    url = f"{protocol}://{ip}:{port}{base}voila/query/{os.environ.get('VOILA_KERNEL_ID')}"
    got: list = []

    async def receive():
        try:
            async with websockets.connect(url, open_timeout=5) as ws:
                got.append(await ws.recv())
        except (TimeoutError, ConnectionRefusedError):
            warnings.warn(f"Failed to connect to {url}", stacklevel=1)

    # In a thread, as Voila's: the kernel's own event loop is running in this one.
    thread = threading.Thread(target=lambda: asyncio.new_event_loop().run_until_complete(receive()))
    thread.start()
    thread.join()
    for key, value in json.loads(got[0]).items() if got else ():
        os.environ[key] = value
