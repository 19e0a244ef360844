"""The README stays true to the code: its scene reference lists every key with its
default, and its test command is the one CI runs."""
from __future__ import annotations

from asph.scene import SCHEMA, reference_markdown

from conftest import ROOT


def test_readme_scene_reference_is_current() -> None:
    readme = (ROOT / "README.md").read_text()
    assert reference_markdown() in readme, "run tools/update_readme.py"
    for group, keys in SCHEMA.items():
        for key in keys:
            assert f"| `{key}` |" in readme, f"&{group} {key} is missing from the README"


def test_ci_runs_the_readme_commands() -> None:
    readme = (ROOT / "README.md").read_text()
    ci = (ROOT / ".ci" / "run").read_text()
    assert "bash tools/install.sh" in readme and "bash tools/install.sh" in ci
    assert "bash tools/test.sh" in readme and "bash tools/test.sh" in ci
