"""Import-time guards that keep the app's kernel start-up short."""

from __future__ import annotations

import sys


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
