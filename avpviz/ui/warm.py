"""A page built once in the server's fork parent, so its kernels find the pure work done.

A page's kernel spent most of its CPU building the charts of the default state (Altair
objects, their Vega-Lite specs, the embedded data): the same for every page that opens
with the shipped results. :func:`warm_page` builds the app's page as ``app.ipynb`` does,
every lazy panel drawn, in a process that is no kernel (widgets without a comm), then
forgets the widgets. What stays are the pure results it memoized: the charts of
:func:`avpviz.charts.memoized` with their specs, and the caches of the readers and the
libraries. A kernel forked afterwards shares them copy-on-write, and its page gets the
same charts, bit for bit, as building them anew (tests/test_page_cache.py).
"""

from __future__ import annotations

import contextlib
import time


@contextlib.contextmanager
def _no_kernel_comms():
    """Widgets made inside get comms that send nothing and register nowhere lasting.

    ipykernel (imported by the fork parent) makes every comm a kernel comm and keeps one
    comm manager per process; here both are the ``comm`` package's defaults, and the
    kernel's manager is left as it was (not created here, for a kernel to inherit).
    """
    import comm

    saved = comm.create_comm, comm.get_comm_manager
    comm.create_comm, comm.get_comm_manager = comm._create_comm, comm._get_comm_manager
    try:
        yield
    finally:
        comm.create_comm, comm.get_comm_manager = saved


def app_page(state) -> tuple:
    """The widgets ``app.ipynb``'s cells make, in their order, over ``state``.

    Returns ``(share, panels, setup)``: the :class:`ShareBar`, the panels by their link
    names (``data``, ``model``, ``train``, ``threshold``, ``replay``, ``export``; the lazy
    ones not drawn yet) and the :class:`SetupLine`. The notebook shows each in its own cell;
    this builds the same page where there is no notebook (the fork parent, tests).
    """
    from avpviz.ui import (
        DataPanel,
        ExportPanel,
        ModelPanel,
        ReplayPanel,
        SetupLine,
        ShareBar,
        ThresholdPanel,
        TrainPanel,
    )

    share = ShareBar(state)
    panels = {"data": DataPanel(state)}
    panels["model"] = ModelPanel(state, lazy=True)
    panels["train"] = TrainPanel(state, lazy=True)
    setup = SetupLine(state)
    panels["threshold"] = ThresholdPanel(state, lazy=True)
    panels["replay"] = ReplayPanel(state, lazy=True)
    panels["export"] = ExportPanel(state)
    return share, panels, setup


def warm_page() -> float:
    """Build the app's page with every panel drawn, then close its widgets.

    Returns the CPU time it took [s]. Raises what building the page raised (the fork
    parent reports it and carries on: kernels then build everything themselves).
    Not for a kernel: it would close the kernel's own widgets.
    """
    from ipywidgets.widgets.widget import _instances

    from avpviz.ui import AppState, vega

    t0 = time.process_time()
    before = set(_instances)  # widgets of the modules (imported with the kernel's comms)
    with _no_kernel_comms(), vega.page_without_bundle():
        try:
            share, panels, _setup = app_page(AppState.default())
            share.read_url("")  # the notebook's last cell
            for panel in panels.values():
                if panel.gate is not None:  # a lazy panel
                    panel.reveal()
        finally:
            for key in [k for k in _instances if k not in before]:
                _instances[key].close()
    return time.process_time() - t0
