"""HTML tables and plain-text readouts of results and operating points."""

from __future__ import annotations

import html
from collections.abc import Sequence

from avpviz import _utils
from avpviz import threshold as th
from avpviz.ui.labels import model_name
from avpviz.ui.style import details_html


def html_table(
    rows: Sequence[Sequence], header: Sequence[str], css: str = "avp-table", bold=None
) -> str:
    """A small HTML table; cells are escaped. ``bold[(i, j)]`` marks best cells."""
    bold = bold or set()
    head = "".join(f"<th>{html.escape(str(h))}</th>" for h in header)
    body = []
    for i, row in enumerate(rows):
        cells = []
        for j, cell in enumerate(row):
            text = html.escape(str(cell))
            cells.append(f"<td><b>{text}</b></td>" if (i, j) in bold else f"<td>{text}</td>")
        body.append("<tr>" + "".join(cells) + "</tr>")
    return (
        f'<table class="{css}"><thead><tr>{head}</tr></thead><tbody>{"".join(body)}</tbody></table>'
    )


METRICS = _utils.METRICS


METRIC_NAMES = _utils.METRIC_LABELS


def metrics_table(result) -> str:
    """HTML of the paper's Table III layout: metrics x models, mean ± std, best per row bold."""
    keys = [m for m in result.models if m in result.summary]
    header = ["Metric"] + [model_name(k) for k in keys]
    rows, bold = [], set()
    for i, metric in enumerate(METRICS):
        means = [result.summary[k][metric]["mean"] for k in keys]
        row = [METRIC_NAMES[metric]]
        for k in keys:
            s = result.summary[k][metric]
            row.append(f"{s['mean']:.3f} ± {s['std']:.3f}")
        finite = [m for m in means if m == m]
        if finite:
            best = max(finite)
            bold |= {(i, j + 1) for j, m in enumerate(means) if m == best}
        rows.append(row)
    times = ["Fit + predict [s]"] + [
        "precomputed"
        if result.cached.get(k)
        else f"{result.fit_seconds.get(k, 0) + result.predict_seconds.get(k, 0):.1f}"
        for k in keys
    ]
    rows.append(times)
    notes = [
        f"<li><b>{html.escape(model_name(k))}</b>: {html.escape(result.notes[k])}</li>"
        for k in keys
        if result.notes.get(k)
    ]
    return (
        html_table(rows, header, bold=bold)
        + "<small>Mean ± std over the folds, each fold scored at its own alarm threshold "
        "(0.5 for classifiers); 'precomputed': taken from the shipped results or the cache, "
        "so no time was spent in this run.</small>"
        + (
            details_html(
                f"{len(notes)} of these models are approximations: how each differs",
                f"<ul class='avp-notes'>{''.join(notes)}</ul>",
            )
            if notes
            else ""
        )
    )


def _num(x: float, digits: int = 4) -> str:
    return "n/a" if x != x else f"{x:.{digits}f}"


def fpfn_text(r: th.Rates) -> str:
    """The plain-text readout (class ``avp-fpfn``) for one operating point, three lines."""
    return (
        f"T = {r.threshold:.3f}   FP = {r.fp:,}   FN = {r.fn:,}   TP = {r.tp:,}   TN = {r.tn:,}\n"
        f"FP rate = {_num(r.fpr)}   FN rate = {_num(r.fnr)}   queue rate = {_num(r.queue_rate)}\n"
        f"precision = {_num(r.precision)}   recall = {_num(r.recall)}   F1 = {_num(r.f1)}   "
        f"accuracy = {_num(r.accuracy)}"
    )


def fpfn_note(r: th.Rates) -> str:
    """A plain sentence for the edge cases of an operating point (empty when none)."""
    if r.tp + r.fp == 0:
        return (
            "At this T no sample scores above the threshold: the detector flags nothing, so "
            "every attack is missed (recall 0) and precision is undefined."
        )
    if r.tn + r.fn == 0:
        return "At this T every sample is flagged: no attack is missed, but every normal one is a false alarm."
    return ""


def confusion_html(r: th.Rates) -> str:
    """A 2 x 2 confusion matrix (class ``avp-confusion``), cells shaded by count."""
    top = max(r.tp, r.fp, r.tn, r.fn, 1)

    def cell(n: int, rgb: str, what: str) -> str:
        alpha = 0.08 + 0.6 * n / top
        return (
            f'<td style="background: rgba({rgb}, {alpha:.2f})" title="{what}">'
            f"<b>{n:,}</b><br><small>{what}</small></td>"
        )

    return (
        '<table class="avp-confusion"><tr><th></th><th>flagged (score &gt; T)</th>'
        "<th>not flagged</th></tr>"
        f"<tr><th>attack</th>{cell(r.tp, '213, 94, 0', 'TP')}{cell(r.fn, '213, 94, 0', 'FN')}</tr>"
        f"<tr><th>normal</th>{cell(r.fp, '0, 114, 178', 'FP')}{cell(r.tn, '0, 114, 178', 'TN')}</tr>"
        "</table>"
    )


def result_scenarios_html(result) -> str:
    """Per model of a result: the share of each scenario's rows flagged at its own threshold."""
    from avpviz.scenarios import KIND_LABELS, scenario_rates

    keys = [k for k in result.models if k in result.scores]
    if not keys:
        return ""
    rates = {k: scenario_rates(result, k) for k in keys}
    first = rates[keys[0]]
    header = ["Model"] + [
        f"{KIND_LABELS.get(kind, kind)} ({name})"
        for name, kind in zip(first.names, first.kinds, strict=True)
    ]
    rows = []
    for k in keys:
        at = rates[k].at()
        rows.append(
            [model_name(k)]
            + ["n/a" if r["share"] != r["share"] else f"{r['share']:.1%}" for r in at]
        )
    return (
        "<b>Rows flagged per scenario</b> "
        + html_table(rows, header, css="avp-table avp-train-scenarios")
        + "<small>Each model at its own alarm threshold (0.5 for classifiers and rules), "
        "out-of-fold scores; the last column is the false-alarm share.</small>"
    )


def margin_html(rows: list[dict], bold_first: bool = False) -> str:
    """The paper's Table IV layout (:func:`avpviz.threshold.margin_table` rows) as HTML.

    ``bold_first`` marks the first row (the margin the reader chose).
    """
    table = [
        [
            r["margin"],
            f"{r['normal_misclassified']:,} / {r['n_normal']:,}",
            f"{r['attack_misclassified']:,} / {r['n_attack']:,}",
            f"{r['fp_rate']:.4f}",
            f"{r['fn_rate']:.5f}",
        ]
        for r in rows
    ]
    header = [
        "Detection margin",
        "Normal misclassified",
        "Attack misclassified",
        "FP rate",
        "FN rate",
    ]
    note = "All out-of-fold samples pooled (the paper used one fold)."
    return html_table(table, header, bold={(0, j) for j in range(5)} if bold_first else None) + (
        f"<small>{note}{' Bold: your margin.' if bold_first else ''}</small>"
    )
