"""ipywidgets panels of the app, one class per panel, shared state in traitlets.

``app.ipynb`` builds an :class:`AppState` and one panel per step::

    state = AppState.default()
    DataPanel(state)
"""

from avpviz.ui.data import DataPanel
from avpviz.ui.export import ExportPanel
from avpviz.ui.model import ModelPanel
from avpviz.ui.replay import ReplayPanel
from avpviz.ui.setup import SetupLine
from avpviz.ui.share import ShareBar
from avpviz.ui.state import AppState
from avpviz.ui.threshold import ThresholdPanel
from avpviz.ui.train import TrainPanel

__all__ = [
    "AppState",
    "DataPanel",
    "ExportPanel",
    "ModelPanel",
    "ReplayPanel",
    "SetupLine",
    "ShareBar",
    "ThresholdPanel",
    "TrainPanel",
]
