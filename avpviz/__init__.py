"""avpviz: teach and review Anomaly Behavior Analysis of AV perception attacks.

The library behind the Voila app ``app.ipynb``. Modules, in import order
(each imports only from those before it)::

    vehicle, schema -> dataset, simulate, fetch -> features -> models, evaluate
    -> threshold -> charts -> ui
"""

from avpviz._imports import skip_slow_iri_validator

# Before anything imports altair (and with it jsonschema): saves 2-4 s of kernel start-up.
skip_slow_iri_validator()

from avpviz.errors import AVPDataError  # noqa: E402

__version__ = "0.1.0"

__all__ = ["AVPDataError", "__version__"]
