"""avpviz: teach and review Anomaly Behavior Analysis of AV perception attacks.

The library behind the Voila app ``app.ipynb``. Modules, in import order
(each imports only from those before it)::

    vehicle, schema, catalog -> dataset, simulate, fetch -> features -> models, evaluate
    -> threshold -> charts -> ui
"""

from avpviz._imports import skip_slow_iri_validator

# Before anything imports altair (and with it jsonschema): saves 2-4 s of kernel start-up.
skip_slow_iri_validator()

from importlib.metadata import PackageNotFoundError, version  # noqa: E402

from avpviz.errors import AVPDataError  # noqa: E402

try:  # the version lives in pyproject.toml only
    __version__ = version("avpviz")
except PackageNotFoundError:  # a source tree that was never installed
    __version__ = "0+unknown"

__all__ = ["AVPDataError", "__version__"]
