"""The app's shared state: what is loaded, what is trained, what is selected."""

from __future__ import annotations

import traitlets as T

from avpviz import vehicle
from avpviz.dataset import Dataset, bundled_dataset


class AppState(T.HasTraits):
    """State shared by the panels; each panel observes the traits it shows.

    ``dataset`` is replaced (never mutated) only after a file loaded
    successfully, so a bad upload leaves the data in use untouched.
    ``results`` maps a label (e.g. ``"paper features, stratified CV"``) to an
    :class:`avpviz.evaluate.CVResult`.
    """

    dataset = T.Instance(Dataset, args=())
    dataset_label = T.Unicode("")
    results = T.Dict()
    params = T.Instance(vehicle.VehicleParams)
    convention = T.Unicode("textbook")
    threshold = T.Float(0.5)

    @T.default("params")
    def _default_params(self):
        return vehicle.QCAR_PAPER

    @classmethod
    def default(cls, with_results: bool = True) -> AppState:
        """The bundled simulated dataset, with shipped results when present."""
        state = cls(dataset=bundled_dataset(), dataset_label="bundled simulated QCar data")
        if with_results:
            state.load_shipped_results()
        return state

    def load_shipped_results(self) -> None:
        """Add the precomputed results for the bundled data (if they match it)."""
        from avpviz import evaluate

        shipped = evaluate.shipped_results(fingerprint=self.dataset.fingerprint())
        if shipped:
            self.results = {**self.results, **shipped}

    def add_result(self, label: str, result) -> None:
        self.results = {**self.results, label: result}

    def set_dataset(self, dataset: Dataset, label: str) -> None:
        """Swap in a new dataset; results trained on another one are dropped."""
        self.results = {}
        self.dataset_label = label
        self.dataset = dataset
