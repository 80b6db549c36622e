"""Data panel: choose, upload or download AVP subsets, and audit what is loaded."""

from __future__ import annotations

import html
import time

import ipywidgets as W

from avpviz import dataset as ds
from avpviz import realism
from avpviz.errors import AVPDataError
from avpviz.ui.panel import Panel
from avpviz.ui.style import STYLE
from avpviz.ui.tables import html_table
from avpviz.ui.upload import UPLOAD_LIMIT, Uploader


def derived_verdict(derived: dict) -> str:
    """The audit table's last cell: are the lateral states computed from speed and steering?

    A car that never moves (every ``|v_x tan(delta)|`` 0) satisfies the identities
    trivially, so such a file cannot tell; :func:`avpviz.dataset.format_audit` says the same.
    """
    if derived["computed"]:
        return "computed"
    if derived.get("moving_rows", 1) == 0:
        return "cannot tell (never moves)"
    return "not simply computed"


def audit_rows(dataset: ds.Dataset) -> list[list]:
    """One audit row per subset (what the panel's table shows)."""
    rows = []
    for s in dataset:
        a = ds.audit(s.frame, s.name)
        d = a["derived"]
        empty_d = a["empty"].get("d_obs", 0) + a["zero"].get("d_obs", 0)
        rows.append(
            [
                s.name,
                "attack" if s.label else "normal",
                s.provenance.get("origin", "?"),
                f"{a['rows']:,}",
                f"{a['duration_s']:.1f}",
                f"{a['median_rate_hz']:.0f}",
                a["runs"],
                f"{empty_d / max(a['rows'], 1):.0%}",
                derived_verdict(d),
            ]
        )
    return rows


def _key(subset: ds.Subset) -> tuple[str, str]:
    """What a verdict was computed on: the subset's name and content hash."""
    return subset.name, subset.provenance.get("sha256") or ds.Dataset((subset,)).fingerprint()


def realism_cells(dataset: ds.Dataset, verdicts: dict) -> list[str]:
    """The audit's 'realism' column: per subset, the verdict against its real file, if judged."""
    cells = []
    pairs = realism.realism_pairs(dataset)
    for s in dataset:
        found = []
        for sim, real in pairs:
            if sim != s.name:
                continue
            v = verdicts.get((_key(dataset[sim]), _key(dataset[real])))
            state = (
                "not judged yet" if v is None else ("realistic" if v["passed"] else "NOT realistic")
            )
            found.append(f"{state} vs {real}")
        cells.append("; ".join(found))
    return cells


BUNDLED_LABEL = "bundled simulated QCar data"


def browser_message(message: str) -> str:
    """``message`` with the server's cache folder replaced by what a browser's user can do.

    :mod:`avpviz.fetch` says "download URL by hand into DIR/" for a terminal user; in
    the page, DIR is a folder of the server (e.g. its ``~/.cache/avpviz/``).
    """
    import re

    return re.sub(
        r"download (\S+) by hand into \S+",
        r"download \1 to your computer and upload it here (Upload as: from file)",
        message,
    )


AUDIT_HEADER = [
    "subset",
    "label",
    "origin",
    "rows",
    "duration [s]",
    "rate [Hz]",
    "runs",
    "distance 0/empty",
    "v_y, psi, r",
]


class DataPanel(Panel):
    """Load data: the bundled simulated set, uploads, or the real AVP files.

    CSS classes: ``avp-dataset`` (what is in use), ``avp-upload`` (file
    picker), ``avp-upload-label`` (normal/attack), ``avp-audit`` (audit
    table), ``avp-fetch`` (download button), ``avp-realism-judge`` (the
    button that judges simulated subsets against their real files, shown when
    both are loaded), ``avp-realism`` (its verdicts), ``avp-error``.

    The realism verdicts (:func:`avpviz.realism.verdict`) are computed only on
    that button's click (seconds per pair: two random-forest tests and 200
    resamples of the real runs), kept in :attr:`verdicts` by the subsets'
    names and contents, and shown in the audit from then on.
    """

    page_name = "data"

    def __init__(self, state, **kwargs):
        super().__init__(state, **kwargs)
        self.in_use = W.HTML()
        self.in_use.add_class("avp-dataset")
        self.bundled_button = W.Button(description="Use bundled data", icon="database")
        self.bundled_button.add_class("avp-bundled")
        self.clear_button = W.Button(description="Clear", icon="trash")
        self.upload_label = W.ToggleButtons(
            options=[("normal", "normal"), ("attack", "attack"), ("from file", "auto")],
            value="auto",
            description="Upload as",
            style={"button_width": "80px"},
            tooltips=[
                "normal driving",
                "attack data",
                "use the file's DataType column",
            ],
        )
        self.upload_label.add_class("avp-upload-label")
        self.uploader = Uploader()
        self.uploader.add_class("avp-upload")
        self.fetch_button = W.Button(
            description="Download real AVP files", icon="download", layout=W.Layout(width="auto")
        )
        self.fetch_button.add_class("avp-fetch")
        self.fetch_progress = W.FloatProgress(
            min=0, max=1, layout=W.Layout(width="300px", display="none")
        )
        self.warning = W.HTML()
        self.notice = W.HTML()
        self.notice.add_class("avp-upload-notice")
        self.results_note = W.HTML()
        self.results_note.add_class("avp-results-note")
        self.audit = W.HTML()
        self.audit.add_class("avp-audit")
        self.realism_button = W.Button(
            description="Judge realism",
            icon="balance-scale",
            tooltip="compare each simulated attack subset with its real file: 60 metrics, the "
            "real runs' spread and two random-forest two-sample tests (seconds per pair)",
            layout=W.Layout(width="auto", display="none"),
        )
        self.realism_button.add_class("avp-realism-judge")
        self.realism = W.HTML()
        self.realism.add_class("avp-realism")
        #: Verdicts computed here, by (simulated, real) subset key (name, content hash).
        self.verdicts: dict[tuple, dict] = {}
        self._bars: dict[tuple, tuple] = {}

        self.bundled_button.on_click(self.guard(lambda _b: self.use_bundled()))
        self.clear_button.on_click(self.guard(lambda _b: self.clear()))
        self.fetch_button.on_click(self.guard(lambda _b: self.fetch()))
        self.realism_button.on_click(self.guard(lambda _b: self.judge_realism()))
        self.uploader.on_file(self.guard(self._on_file))
        state.observe(self.guard(lambda _c: self.refresh()), names="dataset")
        state.observe(self.guard(lambda _c: self._from_link()), names="data_request")

        self.children = [
            STYLE,
            W.HBox(
                [self.bundled_button, self.clear_button, self.fetch_button, self.fetch_progress]
            ),
            W.HBox([self.upload_label, self.uploader]),
            W.HTML(
                f"<small>CSV or CSV.gz with the AVP header, the paper's Table I names or "
                f"avpviz's names; at most {UPLOAD_LIMIT / 2**20:.0f} MiB per file.</small>"
            ),
            self.error,
            self.notice,
            self.in_use,
            self.results_note,
            self.warning,
            self.audit,
            self.realism_button,
            self.status,
            self.realism,
        ]
        self.refresh()

    # ------------------------------------------------------------------ actions

    def use_bundled(self) -> None:
        self.clear_error()
        self.notice.value = ""
        self.state.set_dataset(ds.bundled_dataset(), BUNDLED_LABEL)
        self.state.load_shipped_results()

    def clear(self) -> None:
        self.clear_error()
        self.state.set_dataset(ds.Dataset(), "")

    def load_bytes(self, name: str, data: bytes, label: str | None = None) -> None:
        """Add a file to the dataset in use; on error nothing changes."""
        label = None if label in (None, "auto") else label
        subset = ds.read_subset(data, label=label, name=name)  # raises before any change
        label_now = self.state.dataset_label
        what = (
            label_now
            if "uploaded" in label_now
            else " + ".join(filter(None, [label_now, "uploaded"]))
        )
        self.clear_error()
        replaced = name in self.state.dataset.names
        self.state.set_dataset(self.state.dataset.add(subset), what)
        self.notice.value = (
            f'<div class="avp-warn">{html.escape(name)} was loaded before: this upload '
            "replaced it.</div>"
            if replaced
            else ""
        )

    def _on_file(self, name: str, data: bytes | None, refused: str | None) -> None:
        if refused:
            raise AVPDataError(refused)
        self.load_bytes(name, data, self.upload_label.value)  # type: ignore[arg-type]  # set unless refused

    def _from_link(self) -> None:
        """A link asked for the bundled or the real data (``?data=bundled|real``)."""
        want = self.state.data_request
        if want == "real":
            self.fetch()
        elif want == "bundled" and self.state.dataset_label != BUNDLED_LABEL:
            self.use_bundled()

    def fetch(self) -> None:
        """Download the real AVP files (internet needed) and load them.

        A failure is one line that names no folder of the server (the browser's
        user cannot reach it): download the file and upload it here instead.
        """
        try:
            self._fetch()
        except AVPDataError as exc:
            raise AVPDataError(browser_message(str(exc))) from exc

    def _fetch(self) -> None:
        from avpviz import fetch

        self.clear_error()
        bar = self.fetch_progress
        bar.layout.display = None
        files = list(fetch.REAL_FILES)

        def progress(name, done, total):
            i = files.index(name) if name in files else 0
            part = done / total if total else 0.0
            bar.value = (i + part) / len(files)
            bar.description = name.replace("AVP-", "").replace(".csv", "")

        try:
            paths = fetch.fetch_real(progress=progress)
        finally:
            bar.layout.display = "none"
        new = ds.Dataset()
        for name, path in paths.items():
            new = new.add(ds.read_subset(path, label=fetch.REAL_FILES[name]["label"], name=name))
        self.state.set_dataset(new, "real AVP-Dataset")

    def judge_realism(self) -> None:
        """Compute the realism verdict of every (simulated, real) pair loaded, not yet judged.

        The real file's own figures (the real runs' spread, its halves' AUC) are
        computed once per real file and reused for the next simulated subset.
        """
        dataset = self.state.dataset
        for sim_name, real_name in realism.realism_pairs(dataset):
            sim, real = dataset[sim_name], dataset[real_name]
            key = (_key(sim), _key(real))
            if key in self.verdicts:
                continue
            self.status.value = (
                f"Judging {html.escape(sim_name)} against {html.escape(real_name)}..."
            )
            start = time.perf_counter()
            try:
                spread, halves = self._real_bars(real)
                rows = realism.compare(sim.frame, real.frame, spread=spread, halves_test=halves)
            finally:
                self.status.value = ""
            self.verdicts[key] = {**realism.verdict(rows), "seconds": time.perf_counter() - start}
        self.refresh()

    def _real_bars(self, real: ds.Subset) -> tuple[dict | bool, dict]:
        """The real runs' spread (True for a continuous log: none) and the halves' AUC, cached."""
        key = _key(real)
        if key not in self._bars:
            frame = real.frame
            spread = realism.run_spread(frame) if realism.n_runs(frame) > 1 else True
            self._bars[key] = (spread, realism.halves_auc(frame))
        return self._bars[key]

    def _realism_view(self, dataset: ds.Dataset) -> str:
        """The verdict sentences below the audit (HTML), or what the button would do."""
        pairs = realism.realism_pairs(dataset)
        self.realism_button.layout.display = None if pairs else "none"
        if not pairs:
            return ""
        lines = []
        for sim, real in pairs:
            v = self.verdicts.get((_key(dataset[sim]), _key(dataset[real])))
            if v is None:
                lines.append(f"{sim} against {real}: not judged yet.")
                continue
            source = (
                "the published file, SHA-256 checked"
                if realism.published(dataset[real])
                else "a file of that name, not byte for byte the published one"
            )
            lines.append(
                realism.verdict_sentence(v, sim, real)
                + f" Real data: {source}. Computed here in {v['seconds']:.1f} s."
            )
        rule = (
            "Realistic: every metric within its tolerance or the real runs' spread (a real "
            "file of one continuous run: the tolerance), and the two-sample AUC against the "
            "real file at most that of the real file's own halves (avpviz.realism.verdict). "
            "Judging takes seconds per pair (two random-forest tests, 200 resamples of the "
            "real runs) and runs only when asked."
        )
        return (
            "<div><b>Realism of the simulated subsets</b> (simulated data against the real "
            "AVP files loaded here)</div>"
            + "".join(f"<div>{html.escape(line)}</div>" for line in lines)
            + f"<small>{html.escape(rule)}</small>"
        )

    # ------------------------------------------------------------------ view

    def refresh(self) -> None:
        note = self.state.results_note
        self.results_note.value = f"<small>{html.escape(note)}</small>" if note else ""
        dataset = self.state.dataset
        self.realism.value = self._realism_view(dataset)
        if not len(dataset):
            self.in_use.value = "<b>No data loaded.</b> Use the bundled data or upload files."
            self.audit.value = ""
            self.warning.value = ""
            return
        subsets = ", ".join(
            f"{html.escape(s.name)} ({'attack' if s.label else 'normal'}, {s.rows:,} rows)"
            for s in dataset
        )
        self.in_use.value = (
            f"<b>In use:</b> {html.escape(self.state.dataset_label)} "
            f"&mdash; {dataset.rows:,} rows: {subsets}"
        )
        warnings = []
        if dataset.mixed:
            warnings.append(
                "Real and simulated subsets are mixed: a classifier can learn which source a "
                "sample came from instead of whether it is an attack."
            )
        labels = {s.label for s in dataset}
        if labels != {0, 1}:
            warnings.append("Training needs at least one normal and one attack subset.")
        for sub in dataset:
            for col, why in sub.frame.attrs.get("ignored_columns", {}).items():
                warnings.append(
                    f"{html.escape(sub.name)}: column '{html.escape(col)}' is not numbers and "
                    f"is left out of the analysis ({html.escape(why)})."
                )
        self.warning.value = "".join(f'<div class="avp-warn">{w}</div>' for w in warnings)
        rows, header = audit_rows(dataset), AUDIT_HEADER
        if realism.realism_pairs(dataset):
            cells = realism_cells(dataset, self.verdicts)
            rows = [[*row, cell] for row, cell in zip(rows, cells, strict=True)]
            header = [*AUDIT_HEADER, "realism"]
        self.audit.value = (
            html_table(rows, header)
            + "<small>'computed': lateral speed, yaw angle and yaw rate follow "
            "|v_x tan δ|, atan(v_x tan δ) and k·diff(ψ) on ≥ 99 % of rows, i.e. they are "
            "derived from speed and steering, not sensed (true of the released AVP files); "
            "'cannot tell': the car never moves, all three are 0 and the identities hold "
            "trivially.</small>"
        )
