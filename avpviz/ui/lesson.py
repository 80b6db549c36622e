"""The lesson page: the Threshold panel's lesson in one HTML file that needs no server.

:func:`lesson_html` writes one self-contained page (the Vega libraries inline,
no request to any host): for each chosen model the slider with its readout,
confusion matrix and per-scenario table, the four charts with their operating
points, the cost and false-alarm-rate choices and the paper's Table IV margins;
beside them the data audit table, the run's Table III and the short teaching
texts. The slider's numbers come from the same table of counts as the app's
slider (:mod:`avpviz.slider`), so the page shows the library's values at every
position; it can be posted on a course page, an LMS or GitHub Pages, or handed
out as a file.

``avpviz lesson`` (:mod:`avpviz.cli`) and the Export panel's "Lesson page" button
build it.
"""

from __future__ import annotations

import html
import json
from collections.abc import Sequence
from typing import Any

from avpviz import slider
from avpviz.errors import AVPDataError
from avpviz.threshold import PAPER_MARGINS, ThresholdView, margin_table, threshold_view
from avpviz.ui import vega
from avpviz.ui.labels import model_name
from avpviz.ui.tables import html_table, margin_html, metrics_table

__all__ = ["lesson_html", "lesson_models"]

INTRO = (
    "<p>The paper's detector is <i>D = (f, M)</i>: a model <i>M</i> gives each sample of "
    "the car's log a score <i>f</i> in [0, 1], and the detector raises an alarm when the "
    "score is <b>above the threshold T</b>. Moving T trades false alarms (FP: normal "
    "samples flagged) against missed attacks (FN: attack samples not flagged). The scores "
    "here are out-of-fold: each sample was scored by a model that did not see it in "
    "training.</p>"
)

CHOICES_HELP = (
    "<small>Cost of a FP: what one false alarm costs, counting one missed attack (FN) as 1; "
    "a value of 10 means a false alarm is ten times worse than a miss, which pushes T up. "
    "The buttons search the slider's positions (step 0.001) for the lowest T with the "
    "least total cost, the lowest T whose FP rate meets the target, and the lowest T with "
    "the highest F1.</small>"
)

OFFLINE_NOTE = (
    "<small>This page is a snapshot: the scores were computed when it was made and "
    "everything on it runs in your browser, with no server. Training other models, "
    "uploading data and the replay of a drive need the live app.</small>"
)

_HELP = (
    "<div class='avp-help'><b>Reading the numbers.</b> FP: normal samples flagged (false "
    "alarms); FN: attack samples missed. <b>Queue rate</b>: the share of all samples "
    "flagged, i.e. how much an operator would have to look at. All numbers here pool every "
    "out-of-fold sample into one count (<b>pooled</b>); Table III gives the <b>mean over "
    "the folds</b> of each fold's score at the model's alarm threshold (0.5 for the "
    "classifiers), so its F1 can differ from the pooled F1 here even at the same T. "
    "<i>T = 0</i> flags every sample scoring above 0; at T = 1 nothing is flagged.</div>"
)

_CSS = """
body {font-family: system-ui, sans-serif; max-width: 1100px; margin: 1em auto; padding: 0 1em;}
.avp-table {border-collapse: collapse; font-size: 13px; margin: 4px 0;}
.avp-table td, .avp-table th {border: 1px solid #ccc; padding: 3px 8px; text-align: right;}
.avp-readout {font-family: monospace; font-size: 13px; white-space: pre-wrap;}
.avp-confusion {border-collapse: collapse; font-size: 13px; margin: 4px 0;}
.avp-confusion td, .avp-confusion th {border: 1px solid #ccc; padding: 4px 10px;
  text-align: center; white-space: nowrap;}
.avp-t-row {display: flex; align-items: center; gap: 8px; max-width: 560px;}
.avp-t-label {width: 90px; font-size: 13px;}
.avp-t-range {flex: 1;}
.avp-t-input {width: 72px;}
.avp-t-out {display: flex; flex-flow: row wrap; gap: 12px;}
.avp-chart-grid {display: flex; flex-flow: row wrap; gap: 8px;}
.avp-warn {color: #8a5300;}
.avp-help {font-size: 13px; margin: 6px 0;}
"""

# The page's glue: the model picker, the charts (vega-embed, SVG), the choices.
_LESSON_JS = """
const data = JSON.parse(document.getElementById("avp-lesson-data").textContent);
const charts = {};
let current = null;
const ctl = AVP_SLIDER.mount(document.querySelector(".avp-threshold"), {
  value: data.threshold,
  onMove: (params) => {
    for (const [name, p] of Object.entries(params)) {
      const view = charts[name];
      if (!view) continue;
      for (const [k, v] of Object.entries(p)) view.signal(k, v);
      view.runAsync();
    }
  },
});
async function show(i) {
  const m = data.models[i];
  current = { ...m, table: AVP_SLIDER.decode(m.table, m.table.buffer) };
  document.querySelector(".avp-margin-table").innerHTML = m.margins;
  document.querySelector(".avp-current-model").textContent = m.name;
  await Promise.all(Object.entries(m.specs).map(async ([name, spec]) => {
    charts[name]?.finalize();
    const res = await vegaEmbed(document.querySelector(`.avp-${name}-chart`), spec,
      { renderer: "svg", actions: false });
    charts[name] = res.view;
  }));
  ctl.load(current.table, null);
}
const pick = document.querySelector(".avp-model-select select");
data.models.forEach((m, i) => pick.add(new Option(m.name, String(i))));
pick.addEventListener("change", () => show(Number(pick.value)));
// The choices, over the slider's positions: lowest T of the best.
function choose(how) {
  const t = current.table, G = t.G, nNeg = t.header.n_neg[0], nPos = t.header.n_pos[0];
  let best = -1, score = Infinity;
  for (let k = 0; k < G; k++) {
    const tp = t.tp[k], fp = t.fp[k], fn = nPos - tp;
    let s;
    if (how === "cost") s = Number(document.querySelector(".avp-cost").value) * fp + fn;
    else if (how === "f1") s = -(2 * tp / (2 * tp + fp + fn) || 0);
    else s = fp <= Math.floor(Number(document.querySelector(".avp-target-far").value) * nNeg
      + 1e-9) ? 0 : 1;
    if (s < score) { score = s; best = k; }
  }
  ctl.set(best / t.header.steps);
  document.querySelector(".avp-choice").textContent = `T = ${AVP_SLIDER.fixed(best /
    t.header.steps, 3)}`;
}
document.querySelector(".avp-min-cost").addEventListener("click", () => choose("cost"));
document.querySelector(".avp-for-far").addEventListener("click", () => choose("fpr"));
document.querySelector(".avp-max-f1").addEventListener("click", () => choose("f1"));
show(0).then(() => document.body.classList.add("avp-ready"));
"""


def lesson_models(results: dict, keys: Sequence[tuple[str, str]] | None = None) -> list:
    """The (result label, model key) pairs a lesson shows: ``keys``, or every scored model."""
    pairs = list(keys) if keys else [(lab, k) for lab, r in results.items() for k in r.scores]
    if not pairs:
        raise AVPDataError("a lesson page needs at least one trained model", "lesson")
    for lab, key in pairs:
        if lab not in results or key not in results[lab].scores:
            raise AVPDataError(f"model '{key}' has no scores in '{lab}'", "lesson")
    return pairs


def _margins_html(view: ThresholdView) -> str:
    return margin_html(margin_table(view.y, view.scores, margins=list(PAPER_MARGINS)))


def _model_payload(result, key: str, name: str, threshold: float) -> dict[str, Any]:
    from avpviz import charts

    view = threshold_view(result, key)
    scen = [slider.scenario_rates_of(result, key)]
    table = slider.slider_table([view.sweep], [name], scen if scen[0] is not None else None)
    built = charts.threshold_charts([view], [name], threshold, PAPER_MARGINS[0])
    specs = {
        css: chart.to_dict(validate=False)  # built and validated by avpviz.charts' tests
        for css, chart in zip(("hist", "rates", "roc", "pr"), built, strict=True)
    }
    return {
        "name": name,
        "table": table.encode_text(),
        "specs": specs,
        "margins": _margins_html(view),
    }


def _script_json(obj: Any) -> str:
    """JSON safe inside a ``<script>`` element (no ``</`` can close it)."""
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).replace("</", "<\\/")


def _threshold_section() -> str:
    return f"""
<h2>The threshold T</h2>
<p>Model: <span class="avp-model-select"><select></select></span>
<b class="avp-current-model"></b></p>
<div class="avp-threshold"></div>
{_HELP}
<div class="avp-chart-grid"><div class="avp-hist-chart avp-chart"></div>
<div class="avp-rates-chart avp-chart"></div><div class="avp-roc-chart avp-chart"></div>
<div class="avp-pr-chart avp-chart"></div></div>
<small>FP and FN rate lines: all out-of-fold samples pooled, the numbers above. Shaded: the
10-90 % range of the folds taken one at a time; a wide band means the folds disagree.</small>
<p><label>Cost of a FP <input class="avp-cost" type="number" min="0" value="1" step="0.5">
</label> <button class="avp-min-cost">Minimum cost</button>
<label>Target FP rate <input class="avp-target-far" type="number" min="0" max="1"
value="0.01" step="0.005"></label> <button class="avp-for-far">Meet target FP rate</button>
<button class="avp-max-f1">Maximum F1</button> <span class="avp-choice"></span></p>
{CHOICES_HELP}
<h3>The paper's detection margins (Table IV)</h3>
<small>Inside the band [lo, hi] a sample counts as unsure, against both classes: a normal
sample is misclassified when its score is above lo, an attack sample when below hi.</small>
<div class="avp-margin-table"></div>
"""


def lesson_html(
    results: dict,
    dataset=None,
    keys: Sequence[tuple[str, str]] | None = None,
    threshold: float = 0.5,
    source: str = "",
) -> str:
    """One self-contained HTML page of the threshold lesson.

    Parameters
    ----------
    results : dict
        Result label -> :class:`avpviz.cvresult.CVResult` (as the app's state holds).
    dataset : avpviz.dataset.Dataset, optional
        The data the results were trained on: its audit table is on the page.
    keys : sequence of (label, model key), optional
        The models shown, in order; default every scored model.
    threshold : float
        The slider's first position [score units], rounded to the grid (step 0.001).
    source : str
        One line naming the data (real or simulated) and the run.

    Returns
    -------
    str
        The page; about 1 MB of it is the Vega libraries.
    """
    from avpviz.ui.data import AUDIT_HEADER, audit_rows

    if not (isinstance(threshold, float | int) and 0 <= threshold <= 1):  # False for NaN
        raise AVPDataError(
            f"threshold must be a number in [0, 1], not {threshold!r}", "--threshold"
        )
    T = round(float(threshold) * slider.GRID_STEPS) / slider.GRID_STEPS
    pairs = lesson_models(results, keys)
    names = [f"{model_name(k)} · {lab}" for lab, k in pairs]
    models = [
        _model_payload(results[lab], k, n, T) for (lab, k), n in zip(pairs, names, strict=True)
    ]
    audit = (
        "<h2>The data</h2>" + html_table(audit_rows(dataset), AUDIT_HEADER)
        if dataset is not None
        else ""
    )
    tables = "".join(
        f"<h2>Table III: {html.escape(lab)}</h2>{metrics_table(results[lab])}"
        for lab in dict.fromkeys(lab for lab, _ in pairs)
    )
    data = _script_json({"threshold": T, "models": models})
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>avpviz lesson: the detection threshold</title><style>{_CSS}</style></head>
<body><h1>Choosing the detection threshold</h1>
<p class="avp-source">{html.escape(source)}</p>
{INTRO}{OFFLINE_NOTE}
{_threshold_section()}
{audit}{tables}
<script type="application/json" id="avp-lesson-data">{data}</script>
<script type="module">{vega.standalone_bundle()}</script>
<script type="module">{slider.SLIDER_JS}{_LESSON_JS}</script>
</body></html>
"""


def build(
    data_dir=None,
    models: Sequence[str] | None = None,
    cv: Sequence[str] = ("stratified",),
    features: str = "paper",
    seed: int = 0,
    threshold: float = 0.5,
) -> str:
    """Cross-validate (or read the shipped or cached results) and write the lesson page.

    Parameters
    ----------
    data_dir : path, optional
        Folder with the three real AVP files; None: the bundled simulated data.
    models : sequence of str, optional
        Model keys; default the paper's seven classifiers.
    cv : sequence of str
        CV schemes (:data:`avpviz.evaluate.CV_SCHEMES`), one result each.
    features : str
        Feature set (paper, physics or all).
    seed : int
        Seed of the folds and models.
    threshold : float
        The slider's first position [score units].
    """
    from avpviz import catalog, evaluate, reproduce

    data = reproduce.load_data(data_dir)
    keys = list(models or catalog.PAPER_MODELS)
    results = {
        f"{features}/{scheme}": evaluate.cross_validate(
            data, models=keys, feature_set=features, cv=scheme, seed=seed
        )
        for scheme in cv
    }
    what = "the real AVP files" if data_dir is not None else "the bundled simulated QCar data"
    source = (
        f"Data: {what} ({data.rows:,} rows). Out-of-fold scores of {', '.join(keys)} with "
        f"{features} features, CV {', '.join(cv)}, seed {seed}."
    )
    pairs = [(lab, k) for lab in results for k in keys if k in results[lab].scores]
    return lesson_html(results, data, pairs, threshold=threshold, source=source)
