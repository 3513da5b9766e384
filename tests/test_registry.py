"""Tests of ``swifttrack.registry``: traits, and one list per choice (the registry's)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from swifttrack.config import group_options
from swifttrack.models import BACKBONES
from swifttrack.registry import Registry

ROOT = Path(__file__).resolve().parents[1]

#: Where option names may be listed: the registry and its options (``models/``), the
#: configs, the tests, and the thesis's own figures (keyed by option; checked below).
LISTS_ALLOWED = (
    ROOT / "src" / "swifttrack" / "models",
    ROOT / "reports" / "thesis_values.py",
)
SEARCHED = ("src", "benchmarks", "reports", "hydra_plugins", "sweeps")


def test_traits_are_set_on_the_constructor_and_read_with_a_default() -> None:
    reg: Registry = Registry("thing")

    @reg.register("a", title="The A", sizes=(1, 2))
    def a() -> int:
        return 1

    reg.register("b")(lambda: 2)
    assert reg.trait("a", "sizes") == (1, 2) and reg.title("a") == "The A"
    assert reg.trait("b", "sizes", ()) == () and reg.title("b") == "b"
    with pytest.raises(ValueError, match="thing name must be one of"):
        reg.trait("c", "sizes")


def test_every_backbone_has_a_title_and_the_group_matches_the_registry() -> None:
    assert group_options("backbone") == BACKBONES.names()
    for name in BACKBONES.names():
        assert BACKBONES.title(name) != name or name.isupper(), name
        assert set(BACKBONES.trait(name, "bf16_faster_at", ())) <= {64, 128}


def _option_names(node: ast.AST, names: set[str]) -> set[str]:
    """The option names among the string constants inside ``node`` (``bb_`` rows too)."""
    found = set()
    for sub in ast.walk(node):
        if isinstance(sub, ast.Constant) and isinstance(sub.value, str):
            for part in sub.value.split(","):
                part = part.strip().removeprefix("bb_")
                if part in names:
                    found.add(part)
    return found


def _lists_of(path: Path, names: set[str]) -> list[str]:
    """``file:line`` of each display (tuple, list, set, dict keys) or comma-separated string
    that names two or more options; docstrings are prose and are skipped."""
    tree = ast.parse(path.read_text(), str(path))
    docstrings = {
        id(n.value)
        for n in ast.walk(tree)
        if isinstance(n, ast.Expr) and isinstance(n.value, ast.Constant)
    }
    hits = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Tuple | ast.List | ast.Set):
            parts = node.elts
        elif isinstance(node, ast.Dict):
            parts = [k for k in node.keys if k is not None]
        elif isinstance(node, ast.Constant) and isinstance(node.value, str):
            if id(node) in docstrings:
                continue
            parts = [ast.Constant(p) for p in node.value.split(",")]
        else:
            continue
        per_part = [_option_names(p, names) for p in parts]
        if len(set().union(*per_part)) >= 2 and sum(bool(p) for p in per_part) >= 2:
            hits.append(f"{path.relative_to(ROOT)}:{node.lineno}")
    return hits


def test_no_list_of_backbones_outside_the_registry() -> None:
    names = set(BACKBONES.names())
    hits = []
    for folder in SEARCHED:
        for path in sorted((ROOT / folder).rglob("*.py")):
            if any(path == a or a in path.parents for a in LISTS_ALLOWED):
                continue
            hits += _lists_of(path, names)
    assert not hits, f"lists of backbones outside the registry (derive them from it): {hits}"


def test_the_grep_finds_a_list_where_there_is_one(tmp_path: Path) -> None:
    names = set(BACKBONES.names())
    a, b = sorted(names)[:2]
    sample = ROOT / "tests" / "_sample_lists.py"  # under ROOT for relative_to
    try:
        sample.write_text(
            f'"""Docstring naming {a}, {b}."""\n'
            f'X = ("{a}", "{b}")\nY = "{a},{b}"\nZ = {{("{a}", 1): 1, ("{b}", 1): 2}}\n'
            f'ONE = "{a}"\nROW = ("4.14", "bb_{b}")\n'
        )
        assert [h.split(":")[1] for h in _lists_of(sample, names)] == ["2", "3", "4"]
    finally:
        sample.unlink()


def test_the_thesis_figures_are_keyed_by_the_registry() -> None:
    import sys

    sys.path.insert(0, str(ROOT / "reports"))
    try:
        import thesis_values as TV
    finally:
        sys.path.remove(str(ROOT / "reports"))
    names = set(BACKBONES.names())
    assert set(TV.TABLE_4_12) == names
    for table in (TV.TABLE_4_9, TV.TABLE_4_10):
        assert {row.removeprefix("bb_") for row in table} == names


def test_every_backbone_is_built_by_the_registry_from_its_config_group() -> None:
    """``conf/backbone/<name>.yaml`` holds the backbone's own settings; the training config
    builds the backbone through ``BACKBONES.from_config`` (flownets' ``batchnorm`` is a
    ``backbone.*`` key, not a ``model.*`` one)."""
    from unittest import mock

    from torch import nn

    from swifttrack.training.build import build_model
    from swifttrack.training.pretrain import _compose

    for name in BACKBONES.names():
        with mock.patch.object(BACKBONES, "from_config", wraps=BACKBONES.from_config) as spy:
            model = build_model(_compose([f"backbone={name}"]))
        assert spy.call_count == 1 and spy.call_args.args[0]["name"] == name
        assert model.backbone_name == name
    plain = build_model(_compose(["backbone=flownets"]))
    bn = build_model(_compose(["backbone=flownets", "backbone.batchnorm=true"]))
    assert not any(isinstance(m, nn.BatchNorm2d) for m in plain.backbone.modules())
    assert any(isinstance(m, nn.BatchNorm2d) for m in bn.backbone.modules())
