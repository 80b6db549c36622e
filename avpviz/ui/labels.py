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


def model_group(key: str) -> str:
    """``classifier``, ``rule`` or ``detector`` (trained on normal data only): the menu's groups."""
    from avpviz.catalog import MODELS

    spec = MODELS.get(key)
    if spec is None:
        return "classifier"
    if getattr(spec, "rule", False):  # rule models (a catalog attribute, where present)
        return "rule"
    return "detector" if spec.normal_only else "classifier"


GROUP_ORDER = ("classifier", "rule", "detector")


def model_options(results: dict) -> list[tuple[str, tuple[str, str]]]:
    """Dropdown options: one per (result, model) of the data loaded, grouped.

    Classifiers first, then rules, then detectors; within a group by setting
    (features, CV scheme) in the order trained, then by model. Each label starts
    with its group, so a long menu reads in blocks.
    """
    options = []
    for label, result in results.items():
        for key in result.models:
            if key in result.scores:
                group = model_group(key)
                text = f"{group} · {model_name(key)} · {pretty_label(label)}"
                options.append((GROUP_ORDER.index(group), text, (label, key)))
    options.sort(key=lambda o: o[0])  # stable: the trained order within a group
    return [(text, value) for _g, text, value in options]


def best_model(results: dict) -> tuple[str, str] | None:
    """The (label, key) with the highest mean F1 (the paper tunes T on its best model)."""

    def f1(v):
        label, key = v
        m = results[label].summary.get(key, {}).get("f1", {}).get("mean", float("nan"))
        return -1.0 if m != m else m

    values = [v for _, v in model_options(results)]
    return max(values, key=f1) if values else None


def distinct_names(picks: list[tuple[str, str]], results: dict) -> list[str]:
    """Legend names of ``(label, key)`` picks: the model, plus what tells two apart.

    The same model twice is named with its features and CV scheme (and ArmDisarm)
    where they differ, e.g. ``Random Forest · stratified 5-fold (paper)`` against
    ``Random Forest · runs held out``; different models keep their plain names
    unless two settings are shown, when every name carries its setting.
    """
    names = [model_name(key) for _label, key in picks]
    labels = [label for label, _key in picks]
    if len(set(labels)) <= 1 or len(set(zip(names, labels, strict=True))) < len(picks):
        return names
    parts = [label.split("/") for label in labels]
    out = []
    for name, label, bits in zip(names, labels, parts, strict=True):
        extra = []
        if len({p[0] for p in parts}) > 1:
            extra.append(f"{bits[0]} features")
        if len({p[1] if len(p) > 1 else "" for p in parts}) > 1 and len(bits) > 1:
            extra.append(scheme_label(bits[1]))
        if len({"no-armed" in p for p in parts}) > 1:
            extra.append("no ArmDisarm" if "no-armed" in bits else "with ArmDisarm")
        out.append(" · ".join([name, *extra]) if extra else f"{name} · {pretty_label(label)}")
    return out
