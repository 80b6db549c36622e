"""Import-time guards that keep the app's kernel start-up short."""

from __future__ import annotations

import importlib.util
import sys
import types


def skip_slow_iri_validator() -> None:
    """Keep jsonschema from loading ``rfc3987_syntax`` (2-4 s of import time).

    Altair validates specs with jsonschema, whose format checker imports
    ``rfc3987_syntax`` when installed (Jupyter pulls it in); that package
    compiles about 35 Lark parsers at import (python-jsonschema/jsonschema
    #1428). Vega-Lite specs do not use the ``iri`` formats it checks, so the
    kernel goes without it; jsonschema treats it as not installed. Does
    nothing once jsonschema's format module is loaded.
    """
    if "jsonschema._format" not in sys.modules and "rfc3987_syntax" not in sys.modules:
        sys.modules["rfc3987_syntax"] = None  # type: ignore[assignment]  # import raises ImportError, which jsonschema expects


def lazy_module(name: str) -> types.ModuleType:
    """``name`` as a module object that is imported on first attribute access.

    The app's panels name :mod:`avpviz.charts` (and with it Altair, about 0.3 s
    of CPU and 40 MB per kernel) at module level, but draw their first chart
    only when a panel is shown: with this the import waits until then. Returns
    the module itself when it is already imported (importlib's LazyLoader).
    """
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.find_spec(name)
    if spec is None or spec.loader is None:
        raise ImportError(f"no module named {name!r}")
    spec.loader = importlib.util.LazyLoader(spec.loader)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    parent, _, child = name.rpartition(".")
    if parent:  # as an import would: ``import avpviz.charts`` then ``avpviz.charts.x``
        setattr(sys.modules[parent], child, module)
    return module
