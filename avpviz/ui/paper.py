"""The paper beside avpviz, point by point: a small widget for the Threshold panel.

:func:`paper_checks_widget` lists each of the paper's printed numbers that do
not fit together (:func:`avpviz.findings.paper_checks`) with the check that
shows it, and says what avpviz does instead. The integrator places it in the
Threshold panel (beside the Table IV margins).
"""

from __future__ import annotations

import ipywidgets as W

from avpviz.ui.style import details_html
from avpviz.ui.tables import html_table


def paper_checks_widget(checks: list[dict] | None = None) -> W.HTML:
    """An HTML table: what the paper prints, and the check computed from it.

    Parameters
    ----------
    checks : list of dict, optional
        Default :func:`avpviz.findings.paper_checks`.

    Returns
    -------
    ipywidgets.HTML
        CSS class ``avp-paper``.
    """
    if checks is None:
        from avpviz import findings  # imports avpviz.models (scikit-learn): only when shown

        checks = findings.paper_checks()
    rows = [[c["claim"], c["check"]] for c in checks]
    out = W.HTML(
        details_html(
            "The paper beside avpviz (for reviewers)",
            # sentences, not numbers: these cells wrap (the number tables' cells do not)
            html_table(
                rows, ["What the paper prints", "The check (computed)"], css="avp-table avp-prose"
            )
            + "<small>Source: the paper's own tables and equations; the checks are computed "
            "from its printed numbers, not from the data loaded here.</small>",
        )
    )
    out.add_class("avp-paper")
    return out
