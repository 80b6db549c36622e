"""avpviz: teach and review Anomaly Behavior Analysis of AV perception attacks.

The library behind the Voila app ``app.ipynb``. Modules, in import order
(each imports only from those before it)::

    vehicle, schema -> dataset, simulate, fetch -> features -> models, evaluate
    -> threshold -> charts -> ui
"""

from avpviz.errors import AVPDataError

__version__ = "0.1.0"

__all__ = ["AVPDataError", "__version__"]
