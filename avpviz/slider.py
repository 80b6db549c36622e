"""The threshold slider in the page: what every slider position needs, computed once.

The slider's positions are the grid ``T_k = k / 1000`` (k = 0..1000, step 0.001).
When the shown model changes, :func:`slider_table` counts TP and FP at every
position (TN and FN follow from the class sizes) for each model shown, and,
when the result splits its samples by scenario, the rows flagged per scenario;
:meth:`SliderTable.encode` packs the counts as one little-endian int32 buffer
beside a small JSON header. The page (:data:`SLIDER_JS`) then draws the
readout, the confusion matrix, the per-scenario table and the four charts'
operating points at any position by indexing those arrays: no message to a
kernel, no server at all (the lesson page, :mod:`avpviz.lesson`).

The page's numbers are the library's: the grid's ``T_k`` is the same double in
Python and JavaScript (``k / 1000``), the counts are :meth:`Sweep.at_many` at
those T, the ratios are the same IEEE divisions of the same integers as
:func:`avpviz.threshold._ratios`, and the text is formatted as Python's
``format`` does (ties to even, which ``Number.toFixed`` does not do).
"""

from __future__ import annotations

import base64
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from avpviz.errors import AVPDataError
from avpviz.threshold import Sweep

__all__ = [
    "GRID_STEPS",
    "SLIDER_JS",
    "ScenarioCounts",
    "SliderTable",
    "grid",
    "scenario_rates_of",
    "slider_table",
]

#: Slider positions minus one: T_k = k / GRID_STEPS, k = 0..GRID_STEPS.
GRID_STEPS = 1000


def grid() -> np.ndarray:
    """The slider's thresholds ``k / 1000`` [score units], the doubles JavaScript computes."""
    return np.arange(GRID_STEPS + 1) / GRID_STEPS


@dataclass(frozen=True)
class ScenarioCounts:
    """Rows flagged per scenario (subset) of one model at every slider position.

    Attributes
    ----------
    names : tuple of str
        Subset names, in the order shown.
    labels : tuple of str
        What each subset is, in words (e.g. "laser on a moving car").
    rows : tuple of int
        Tested rows per subset [samples].
    flagged : ndarray of int, shape (subsets, GRID_STEPS + 1)
        Rows with score > T_k per subset [samples].
    """

    names: tuple[str, ...]
    labels: tuple[str, ...]
    rows: tuple[int, ...]
    flagged: np.ndarray


@dataclass(frozen=True)
class SliderTable:
    """Counts of the shown models at every slider position (see the module's text).

    Attributes
    ----------
    names : tuple of str
        Model names as shown (one or two: the shown model, then the compared one).
    n_pos, n_neg : tuple of int
        Attack and normal samples of each model's sweep.
    tp, fp : ndarray of int, shape (models, GRID_STEPS + 1)
        Attacks and normal samples flagged at each T_k.
    scenarios : tuple of ScenarioCounts or None
        One per model when the result has scenarios, else None.
    """

    names: tuple[str, ...]
    n_pos: tuple[int, ...]
    n_neg: tuple[int, ...]
    tp: np.ndarray
    fp: np.ndarray
    scenarios: tuple[ScenarioCounts | None, ...] = field(default=())

    def encode(self) -> tuple[dict[str, Any], bytes]:
        """A JSON header and one int32 buffer: tp, fp, then each model's scenario counts."""
        parts = [self.tp, self.fp]
        scen: list[dict[str, Any] | None] = []
        for s in self.scenarios:
            if s is None:
                scen.append(None)
                continue
            scen.append({"names": list(s.names), "labels": list(s.labels), "rows": list(s.rows)})
            parts.append(s.flagged)
        top = max((int(p.max()) for p in parts if p.size), default=0)
        if top >= 2**31:
            raise AVPDataError(f"{top:,} samples do not fit the page's int32 counts")
        buf = b"".join(np.ascontiguousarray(p, dtype="<i4").tobytes() for p in parts)
        header = {
            "steps": GRID_STEPS,
            "names": list(self.names),
            "n_pos": list(self.n_pos),
            "n_neg": list(self.n_neg),
            "scenarios": scen,
        }
        return header, buf

    def encode_text(self) -> dict[str, Any]:
        """:meth:`encode` as one JSON object, the buffer in base64 (for an HTML file)."""
        header, buf = self.encode()
        return {**header, "buffer": base64.b64encode(buf).decode("ascii")}


def scenario_rates_of(result, key: str):
    """Rows flagged per scenario of a result's model (:func:`avpviz.scenarios.scenario_rates`).

    None where that module does not exist (a version without per-scenario counts).
    """
    try:
        from avpviz.scenarios import scenario_rates
    except ImportError:
        return None
    return scenario_rates(result, key)


def _scenarios_on_grid(scenario_rates: Any, g: np.ndarray) -> ScenarioCounts:
    """From an object with ``names``, ``kinds``, ``rows`` and ``on_grid(thresholds)``."""
    try:  # the scenarios' names in words (avpviz.scenarios, where it exists)
        from avpviz.scenarios import KIND_LABELS as words
    except ImportError:
        words = {}
    kinds = tuple(str(k) for k in scenario_rates.kinds)
    return ScenarioCounts(
        names=tuple(str(n) for n in scenario_rates.names),
        labels=tuple(words.get(k, k) for k in kinds),
        rows=tuple(int(r) for r in scenario_rates.rows),
        flagged=np.asarray(scenario_rates.on_grid(g), dtype=np.int64),
    )


def slider_table(
    sweeps: Sequence[Sweep],
    names: Sequence[str],
    scenarios: Sequence[Any] | None = None,
) -> SliderTable:
    """Count every slider position of one or more models.

    Parameters
    ----------
    sweeps : sequence of Sweep
        The models' sweeps (the shown model first).
    names : sequence of str
        Their names as shown.
    scenarios : sequence, optional
        Per model, None or either a :class:`ScenarioCounts` or an object with
        ``names``, ``kinds``, ``rows`` and ``on_grid(thresholds)`` (rows flagged per
        subset, shape (subsets, thresholds); :func:`avpviz.scenarios.scenario_rates`).

    Returns
    -------
    SliderTable
    """
    if not sweeps or len(sweeps) != len(names):
        raise AVPDataError("slider_table needs one name per sweep, and at least one sweep")
    g = grid()
    counts = [s.at_many(g) for s in sweeps]
    scen: tuple[ScenarioCounts | None, ...] = ()
    if scenarios is not None:
        if len(scenarios) != len(sweeps):
            raise AVPDataError("slider_table: one scenarios entry (or None) per sweep")
        scen = tuple(
            s if s is None or isinstance(s, ScenarioCounts) else _scenarios_on_grid(s, g)
            for s in scenarios
        )
        for s in scen:
            if s is not None and s.flagged.shape != (len(s.names), len(g)):
                raise AVPDataError(
                    f"scenario counts have shape {s.flagged.shape}, "
                    f"expected {(len(s.names), len(g))}"
                )
    return SliderTable(
        names=tuple(names),
        n_pos=tuple(s.n_pos for s in sweeps),
        n_neg=tuple(s.n_neg for s in sweeps),
        tp=np.stack([c["tp"] for c in counts]),
        fp=np.stack([c["fp"] for c in counts]),
        scenarios=scen,
    )


# The page's half: plain functions (no import, no export), shared by the app's slider
# widget (avpviz.ui.live) and the lesson page (avpviz.lesson). ``AVP_SLIDER`` holds them.
SLIDER_JS = r"""
const AVP_SLIDER = (() => {
  const comma = (n) => String(n).replace(/\B(?=(\d{3})+(?!\d))/g, ",");
  // Python's f"{x:.{d}f}": the exact double rounded, ties to even. Number.toFixed rounds an
  // exact tie up; a tie is exact only for x = j / 2^(d+1) with j odd (x * 2^(d+1) is exact).
  const fixed = (x, d) => {
    const s = x.toFixed(d);
    const j = x * 2 ** (d + 1);
    if (!(x >= 0) || !Number.isInteger(j) || j % 2 !== 1) return s;
    const up = (j * 5 ** d + 1) / 2;  // toFixed's digits, as an integer
    return up % 2 === 0 ? s : ((up - 1) / 10 ** d).toFixed(d);
  };
  const num = (x, d = 4) => (Number.isNaN(x) ? "n/a" : fixed(x, d));
  const div = (a, b) => (b ? a / b : NaN);
  const esc = (s) => String(s).replace(/[&<>"']/g,
    (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#x27;" })[c]);

  function decode(header, bytes) {
    // bytes: Uint8Array, DataView or ArrayBuffer, or a base64 string (the lesson page)
    let u8;
    if (typeof bytes === "string") {
      const bin = atob(bytes);
      u8 = new Uint8Array(bin.length);
      for (let i = 0; i < bin.length; i++) u8[i] = bin.charCodeAt(i);
    } else if (bytes instanceof ArrayBuffer) {
      u8 = new Uint8Array(bytes);
    } else {
      u8 = new Uint8Array(bytes.buffer, bytes.byteOffset, bytes.byteLength);
    }
    const all = new Int32Array(u8.slice().buffer);  // copied: aligned for Int32Array
    const G = header.steps + 1, M = header.names.length;
    let at = 0;
    const take = (n) => { const a = all.subarray(at, at + n); at += n; return a; };
    const tp = take(M * G), fp = take(M * G);
    const scen = (header.scenarios ?? []).map((s) =>
      s === null ? null : { ...s, flagged: take(s.names.length * G) });
    return { header, G, M, tp, fp, scen };
  }

  // Counts and ratios of model m at slider position k (as avpviz.threshold.Rates).
  function rates(table, m, k, T, exact) {
    const h = table.header, G = table.G;
    const tp = exact ? exact.tp[m] : table.tp[m * G + k];
    const fp = exact ? exact.fp[m] : table.fp[m * G + k];
    const nPos = h.n_pos[m], nNeg = h.n_neg[m];
    const tn = nNeg - fp, fn = nPos - tp, n = nPos + nNeg;
    const recall = div(tp, nPos);
    return {
      threshold: T, tp, fp, tn, fn, fpr: div(fp, nNeg), fnr: div(fn, nPos), tpr: recall,
      precision: div(tp, tp + fp), recall, f1: div(2 * tp, 2 * tp + fp + fn),
      accuracy: div(tp + tn, n), queue_rate: div(tp + fp, n), n_pos: nPos, n_neg: nNeg,
    };
  }

  // avpviz.ui.tables.fpfn_text, fpfn_note and confusion_html, character for character.
  const readout = (r) =>
    `T = ${fixed(r.threshold, 3)}   FP = ${comma(r.fp)}   FN = ${comma(r.fn)}   ` +
    `TP = ${comma(r.tp)}   TN = ${comma(r.tn)}\n` +
    `FP rate = ${num(r.fpr)}   FN rate = ${num(r.fnr)}   queue rate = ${num(r.queue_rate)}\n` +
    `precision = ${num(r.precision)}   recall = ${num(r.recall)}   F1 = ${num(r.f1)}   ` +
    `accuracy = ${num(r.accuracy)}`;
  const note = (r) => {
    if (r.tp + r.fp === 0) return "At this T no sample scores above the threshold: the " +
      "detector flags nothing, so every attack is missed (recall 0) and precision is undefined.";
    if (r.tn + r.fn === 0) return "At this T every sample is flagged: no attack is missed, " +
      "but every normal one is a false alarm.";
    return "";
  };
  function confusion(r) {
    const top = Math.max(r.tp, r.fp, r.tn, r.fn, 1);
    const cell = (n, rgb, what) => `<td style="background: rgba(${rgb}, ` +
      `${fixed(0.08 + 0.6 * n / top, 2)})" title="${what}"><b>${comma(n)}</b><br>` +
      `<small>${what}</small></td>`;
    return '<table class="avp-confusion"><tr><th></th><th>flagged (score &gt; T)</th>' +
      "<th>not flagged</th></tr>" +
      `<tr><th>attack</th>${cell(r.tp, "213, 94, 0", "TP")}${cell(r.fn, "213, 94, 0", "FN")}</tr>` +
      `<tr><th>normal</th>${cell(r.fp, "0, 114, 178", "FP")}${cell(r.tn, "0, 114, 178", "TN")}</tr>` +
      "</table>";
  }
  // Rows flagged per scenario at position k, each shown model a column pair.
  function scenarios(table, k, exact) {
    const shown = table.scen.map((s, m) => [s, m]).filter(([s]) => s !== null);
    if (!shown.length) return "";
    const [first] = shown[0];
    const head = shown.map(([, m]) => `<th>${esc(table.header.names[m])}: flagged</th>`).join("");
    const body = first.names.map((name, i) => {
      const cells = shown.map(([s, m]) => {
        const j = s.names.indexOf(name);
        if (j < 0) return "<td>n/a</td>";
        const f = exact?.flagged?.[m] ? exact.flagged[m][j] : s.flagged[j * table.G + k];
        const rows = s.rows[j];
        const share = rows ? `${fixed(100 * f / rows, 1)} %` : "n/a";
        return `<td>${comma(f)} / ${comma(rows)} (${share})</td>`;
      }).join("");
      return `<tr><td>${esc(first.labels[i])} (${esc(name)})</td>${cells}</tr>`;
    }).join("");
    return `<table class="avp-table"><thead><tr><th>Scenario</th>${head}</tr></thead>` +
      `<tbody>${body}</tbody></table><small>Rows with score &gt; T in each scenario ` +
      "(all out-of-fold samples pooled).</small>";
  }
  // The four charts' params at T (avpviz.threshold.operating_xy: -1 = undefined precision).
  function chartParams(table, k, T, exact) {
    const roc = { threshold: T }, pr = { threshold: T };
    for (let m = 0; m < table.M; m++) {
      const r = rates(table, m, k, T, exact);
      roc[`op${m}_x`] = r.fpr; roc[`op${m}_y`] = r.tpr;
      pr[`op${m}_x`] = r.recall; pr[`op${m}_y`] = Number.isNaN(r.precision) ? -1 : r.precision;
    }
    return { hist: { threshold: T }, rates: { threshold: T }, roc, pr };
  }

  // Position of T on the grid, or -1 when T is off it (a threshold set by the kernel).
  const position = (table, T) => {
    const k = Math.round(T * table.header.steps);
    return k / table.header.steps === T ? k : -1;
  };

  // The slider, the number box and the readouts in `el`. opts: value, onMove(T, k) after
  // each move, onSettle(T) (release; at most every `settleMs` while dragging).
  function mount(el, opts) {
    el.innerHTML = "";
    const row = document.createElement("div");
    row.className = "avp-t-row";
    row.innerHTML = '<label class="avp-t-label">Threshold T</label>' +
      '<input type="range" class="avp-t-range" min="0" max="1000" step="1" ' +
      'aria-label="Threshold T">' +
      '<input type="number" class="avp-t-input" min="0" max="1" step="0.001" ' +
      'aria-label="Threshold T, typed">';
    const out = document.createElement("div");
    out.className = "avp-t-out";
    out.innerHTML = '<div class="avp-fpfn"><pre class="avp-readout"></pre></div>' +
      '<div class="avp-confusion-box"></div>';
    const warn = document.createElement("div");
    warn.className = "avp-fpfn-note";
    const scen = document.createElement("div");
    scen.className = "avp-scenarios";
    el.append(row, out, warn, scen);
    const range = row.querySelector(".avp-t-range"), box = row.querySelector(".avp-t-input");
    const pre = out.querySelector("pre"), matrix = out.querySelector(".avp-confusion-box");
    const state = { table: null, T: opts.value ?? 0.5, exact: null, note: null, scen: null };
    let lastSettle = 0, settleTimer = null;

    function draw() {
      const t = state.table;
      if (!t) {
        pre.textContent = (typeof opts.empty === "function" ? opts.empty() : opts.empty) ?? "";
        matrix.innerHTML = warn.innerHTML = scen.innerHTML = "";
        return;
      }
      const T = state.T, k = position(t, T);
      const exact = k < 0 && state.exact && state.exact.T === T ? state.exact : null;
      const kk = k < 0 ? Math.min(t.header.steps, Math.max(0, Math.floor(T * t.header.steps)))
        : k;
      const r = rates(t, 0, kk, T, exact);
      pre.textContent = readout(r);
      matrix.innerHTML = confusion(r);
      const n = note(r);
      if (n !== state.note) {
        warn.innerHTML = n ? `<div class="avp-warn">${esc(n)}</div>` : "";
        state.note = n;
      }
      const s = scenarios(t, kk, exact);
      if (s !== state.scen) { scen.innerHTML = s; state.scen = s; }
      opts.onMove?.(chartParams(t, kk, T, exact), T);
    }
    // The kernel hears T on release at once, and while dragging at most every 250 ms,
    // always from a task of its own: a move's task only draws (nothing waits on a send).
    function settle(now) {
      clearTimeout(settleTimer);
      if (now) {
        lastSettle = performance.now();
        opts.onSettle?.(state.T);
        return;
      }
      const since = performance.now() - lastSettle;
      settleTimer = setTimeout(() => settle(true), Math.max(0, (opts.settleMs ?? 250) - since));
    }
    function set(T, { fromUser = false, release = false } = {}) {
      T = Math.min(1, Math.max(0, T));
      state.T = T;
      const k = Math.round(T * 1000);
      range.value = String(k);
      if (document.activeElement !== box || !fromUser) box.value = fixed(T, 3);
      draw();
      if (fromUser) settle(release);
    }
    const fromRange = (release) => set(Number(range.value) / 1000, { fromUser: true, release });
    range.addEventListener("input", () => fromRange(false));
    range.addEventListener("change", () => fromRange(true));
    // Keyboard: arrows 0.01, PageUp/PageDown 0.1, Home/End the ends; the box takes 0.001.
    range.addEventListener("keydown", (ev) => {
      const steps = { ArrowRight: 10, ArrowUp: 10, ArrowLeft: -10, ArrowDown: -10,
        PageUp: 100, PageDown: -100 };
      let k = Number(range.value);
      if (ev.key in steps) k = Math.min(1000, Math.max(0, k + steps[ev.key]));
      else if (ev.key === "Home") k = 0;
      else if (ev.key === "End") k = 1000;
      else return;
      ev.preventDefault();
      set(k / 1000, { fromUser: true });
    });
    range.addEventListener("keyup", (ev) => {
      if (ev.key.startsWith("Arrow") || ev.key.startsWith("Page") || ev.key === "Home" ||
        ev.key === "End") settle(true);
    });
    const typed = () => {
      const v = Number(box.value);
      if (box.value.trim() === "" || !Number.isFinite(v)) { box.value = fixed(state.T, 3); return; }
      set(Math.round(Math.min(1, Math.max(0, v)) * 1000) / 1000, { fromUser: true, release: true });
      box.value = fixed(state.T, 3);
    };
    box.addEventListener("change", typed);
    box.addEventListener("keydown", (ev) => { if (ev.key === "Enter") typed(); });
    return {
      set: (T) => set(T),
      load: (table, exact) => { state.table = table; state.exact = exact; state.note = null;
        state.scen = null; set(state.T); },
      pin: (exact) => { state.exact = exact; },
      get T() { return state.T; },
      range, box,
    };
  }
  return { comma, fixed, decode, rates, readout, note, confusion, scenarios, chartParams,
    position, mount };
})();
"""
