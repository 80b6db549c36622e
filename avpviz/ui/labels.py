"""Names the panels show for results and models: one wording everywhere."""

from __future__ import annotations


def result_label(feature_set: str, cv: str, include_armed: bool = True, drop=()) -> str:
    """The key a training result is filed under (as the shipped results are).

    ``drop``: paper columns left out (``paper/runs/drop-armed+v_x``).
    """
    return (
        f"{feature_set}/{cv}"
        + ("" if include_armed else "/no-armed")
        + (f"/drop-{'+'.join(drop)}" if drop else "")
    )


def scheme_label(scheme: str) -> str:
    """A CV scheme's short description (``"runs"`` -> ``"runs held out"``), one wording everywhere."""
    from avpviz import evaluate

    return evaluate.CV_DESCRIPTIONS.get(scheme, (f"{scheme} CV",))[0]


def pretty_label(label: str) -> str:
    """``paper/runs`` -> ``paper features, runs held out`` for menus."""
    parts = label.split("/")
    if len(parts) < 2:
        return label
    text = f"{parts[0]} features, {scheme_label(parts[1])}"
    text += ", no ArmDisarm" if "no-armed" in parts[2:] else ""
    for p in parts[2:]:
        if p.startswith("drop-"):
            text += ", without " + ", ".join(p[5:].split("+"))
    return text


def model_name(key: str) -> str:
    """Display name of a model key (the key itself when unknown)."""
    from avpviz.catalog import MODELS  # not avpviz.models: no scikit-learn before training

    return MODELS[key].name if key in MODELS else key


def model_options(results: dict) -> list[tuple[str, tuple[str, str]]]:
    """Dropdown options: one per (result, model)."""
    options = []
    for label, result in results.items():
        for key in result.models:
            if key in result.scores:
                options.append((f"{model_name(key)} · {pretty_label(label)}", (label, key)))
    return options


def best_model(results: dict) -> tuple[str, str] | None:
    """The (label, key) with the highest mean F1 (the paper tunes T on its best model)."""

    def f1(v):
        label, key = v
        m = results[label].summary.get(key, {}).get("f1", {}).get("mean", float("nan"))
        return -1.0 if m != m else m

    values = [v for _, v in model_options(results)]
    return max(values, key=f1) if values else None
