"""The style sheet of the app's panels (one ``<style>`` widget)."""

from __future__ import annotations

import ipywidgets as W

STYLE = W.HTML(
    """<style>
.avp-table {border-collapse: collapse; font-size: 13px; margin: 4px 0;}
.avp-table th, .avp-table td {border-bottom: 1px solid #ddd; padding: 2px 8px; text-align: right;}
.avp-table th:first-child, .avp-table td:first-child {text-align: left;}
.avp-error-text {color: #a40000; background: #fff0f0; border-left: 4px solid #D55E00; padding: 4px 8px;}
.avp-warn {color: #6b4e00; background: #fff8e0; border-left: 4px solid #E69F00; padding: 4px 8px;}
.avp-badge-ok {background: #009E73; color: white; padding: 1px 8px; border-radius: 8px;}
.avp-badge-bad {background: #D55E00; color: white; padding: 1px 8px; border-radius: 8px;}
.avp-readout {font-family: monospace; font-size: 13px; white-space: pre-wrap; word-break: normal; overflow-wrap: normal;}
.avp-table td {white-space: nowrap;}
.avp-table.avp-prose td {white-space: normal; text-align: left; vertical-align: top; max-width: 60ch;}
.avp-confusion {border-collapse: collapse; font-size: 13px; margin: 4px 0;}
.avp-confusion td, .avp-confusion th {border: 1px solid #ccc; padding: 4px 10px; text-align: center; white-space: nowrap;}
.avp-chart-grid {display: grid; grid-template-columns: repeat(auto-fit, minmax(480px, 1fr)); gap: 8px; max-width: 100%;}
.avp-chart-grid > * {min-width: 0; overflow-x: auto;}
.avp-current-model {font-size: 13px;}
.avp-downloads a, a.avp-download {color: #0b5cad; text-decoration: underline; cursor: pointer;}
.avp-help {font-size: 12px; color: #333;}
details.avp-details {margin: 4px 0; font-size: 12px; color: #333;}
details.avp-details > summary {cursor: pointer; color: #0b5cad;}
</style>"""
)


def details_html(summary: str, body: str) -> str:
    """Reviewer material, folded by default: ``<details class="avp-details">``.

    ``summary`` is plain text (escaped); ``body`` is HTML. A student reads the
    panel without it; a reviewer opens it with one click.
    """
    import html

    return f'<details class="avp-details"><summary>{html.escape(summary)}</summary>{body}</details>'
