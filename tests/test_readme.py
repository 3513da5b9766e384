"""What a new user reads in README.md holds for the config: the groups it lists exist, the
defaults list names only existing groups, and the default backbone it names is the one
``conf/train.yaml`` selects."""

from __future__ import annotations

import re
from pathlib import Path

from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def _listed_conf_groups() -> list[str]:
    """The groups of the README's layout block: the ``conf/`` entry and its continuation."""
    block = re.search(r"^conf/\s+Hydra config groups: (.*?)\n(?=\S)", README, re.M | re.S)
    assert block, "README.md: no 'conf/  Hydra config groups: ...' line in the layout"
    return [g.strip() for g in " ".join(block.group(1).split()).split(",")]


def test_readme_lists_only_config_groups_that_exist():
    groups = _listed_conf_groups()
    assert "backbone" in groups and "debug" in groups
    missing = [g for g in groups if not (ROOT / "conf" / g).is_dir()]
    assert not missing, f"README.md lists config groups without a conf/<group>/: {missing}"


def test_train_defaults_name_existing_groups():
    defaults = OmegaConf.to_container(OmegaConf.load(ROOT / "conf" / "train.yaml"))["defaults"]
    for entry in defaults:
        if not isinstance(entry, dict):
            continue  # _self_
        (key,) = entry
        if key.startswith("override "):
            continue
        group = key.split("@")[0]
        assert (ROOT / "conf" / group).is_dir() or (ROOT / group).is_dir(), (
            f"conf/train.yaml: defaults entry {key!r} names no config group"
        )


def test_readme_default_backbone_is_the_configs():
    said = re.search(r"default backbone is `(\w+)`", README)
    assert said, "README.md: no 'default backbone is `<name>`' sentence"
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("train")
    assert cfg.backbone.name == said.group(1)
    assert cfg.loss.name == "essential" and f"theta {cfg.loss.theta}" in README


def test_architecture_names_every_module_under_src():
    arch = (ROOT / "docs" / "ARCHITECTURE.md").read_text()
    modules = sorted(p.relative_to(ROOT / "src").as_posix() for p in (ROOT / "src").rglob("*.py"))
    missing = [m for m in modules if f"`{m}`" not in arch]
    assert not missing, f"docs/ARCHITECTURE.md does not name these modules: {missing}"


def test_readme_is_the_users_page_at_most_300_lines():
    lines = README.count("\n")
    assert lines <= 300, f"README.md has {lines} lines; details go to docs/GUIDE.md"
