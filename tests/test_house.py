"""House rules a reviewer would otherwise check by hand (CONTRIBUTING.md)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "avpviz"

#: Longest function [lines, docstring included] that needs no reason on its ``def`` line.
MAX_LINES = 120


def long_functions_without_reason(root: Path, max_lines: int = MAX_LINES) -> list[str]:
    """``file:line name (n lines)`` of each function over ``max_lines`` lines whose
    ``def`` line carries no comment giving a reason (``# long: ...`` or a ``# noqa``
    followed by words)."""
    found = []
    for path in sorted(root.rglob("*.py")):
        lines = path.read_text().splitlines()
        for node in ast.walk(ast.parse("\n".join(lines))):
            if not isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                continue
            n = node.end_lineno - node.lineno + 1
            if n <= max_lines:
                continue
            comment = lines[node.lineno - 1].partition("#")[2]
            words = comment.split(None, 1)[1] if comment.strip().startswith("noqa") else comment
            if not comment or len(words.replace("long:", "").split()) < 4:
                found.append(
                    f"{path.relative_to(root.parent)}:{node.lineno} {node.name} ({n} lines)"
                )
    return found


def test_no_function_over_120_lines_without_a_stated_reason():
    assert long_functions_without_reason(PACKAGE) == []


@pytest.mark.parametrize(
    ("comment", "flagged"),
    [
        ("", True),
        ("  # long", True),
        ("  # long: one spec read top to bottom", False),
        ("  # noqa: C901  one loop over runs, draws in order", False),
        ("  # noqa: C901", True),
    ],
)
def test_the_length_rule_fails_on_a_long_function_without_a_reason(tmp_path, comment, flagged):
    package = tmp_path / "pkg"
    package.mkdir()
    body = "\n".join(f"    x{i} = {i}" for i in range(MAX_LINES))
    (package / "m.py").write_text(f"def f():{comment}\n{body}\n\n\ndef g():\n    return 1\n")
    assert bool(long_functions_without_reason(package)) is flagged
