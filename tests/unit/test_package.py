"""The installed package stands alone: it never reads the source tree (its data is package
data, asph.resources), every module imports, and the figure registry covers every scene kind.
Whether a wheel really runs outside the checkout is checked by hand (docs/DESIGN.md, "Python
package": `pip wheel`, a fresh venv, `asph run` elsewhere)."""
from __future__ import annotations

import importlib
import pkgutil
import re

import pytest

import asph
from asph import resources
from asph.scene import SCHEMA

from conftest import ROOT

PACKAGE = ROOT / "src" / "python" / "asph"

#: Ways the package could reach into a checkout: parents of __file__, the repository's
#: tests/, runs/ or build/ as path components.
SOURCE_TREE = [re.compile(p) for p in (
    r"parents\[",
    r"\.parent\.parent",
    r"/\s*[\"'](tests|runs|build)[\"']",
    r"Path\(\s*[\"'](tests|runs|build)\b",
    r"[\"']tests/data[\"']",
)]


def code_lines(text: str) -> list[tuple[int, str]]:
    """(line number, text) of the lines that are not comments."""
    return [(k, line) for k, line in enumerate(text.splitlines(), 1) if not line.lstrip().startswith("#")]


def source_tree_references() -> list[str]:
    found = []
    for path in sorted(PACKAGE.rglob("*.py")):
        for k, line in code_lines(path.read_text()):
            if any(p.search(line) for p in SOURCE_TREE):
                found.append(f"{path.relative_to(ROOT)}:{k}: {line.strip()}")
    return found


def test_the_package_never_reads_the_source_tree() -> None:
    found = source_tree_references()
    assert not found, "the installed package would look into a checkout:\n" + "\n".join(found)


def test_the_scan_would_see_a_reference(tmp_path) -> None:
    lines = ['DATA = Path(__file__).resolve().parents[3] / "tests" / "data"',
             'p = here.parent.parent / "build"', 'x = Path("runs") / name', 'y = root / "tests/data"']
    assert all(any(p.search(line) for p in SOURCE_TREE) for line in lines)
    assert not any(p.search('Path("out") / "reference"') for p in SOURCE_TREE)


def modules() -> list[str]:
    return sorted(m.name for m in pkgutil.walk_packages(asph.__path__, "asph.") if not m.name.endswith("__main__"))


def test_every_module_imports() -> None:
    names = modules()
    for sub in ("analysis", "figures", "bench", "reference", "ic"):
        assert f"asph.{sub}" in names
    assert {"asph.analysis.pancake2d", "asph.figures.pancake2d", "asph.bench.pm", "asph.resources"} <= set(names)
    for name in names:
        importlib.import_module(name)


def test_analysis_never_imports_the_engine() -> None:
    import ast
    engine_side = {"_engine", "engine", "driver", "probes", "study", "stability", "bench", "cli"}
    for path in sorted((PACKAGE / "analysis").glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                names = [node.module or ""] + [a.name for a in node.names]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            else:
                continue
            hit = {n for name in names for n in name.split(".")} & engine_side
            assert not hit, f"{path.relative_to(ROOT)}:{node.lineno} imports {hit}: analysis is arrays in, numbers out"


def installed_data(kind: str) -> list[str]:
    """The file names of meson.build's install_data() call whose install_dir ends in `kind`."""
    build = (ROOT / "meson.build").read_text()
    calls = re.findall(r"install_data\((.*?)\)\n", build, flags=re.S)
    for call in calls:
        if re.search(rf"install_dir:[^\n]*'{kind}'\s*,", call):
            return [p.rsplit("/", 1)[-1] for p in re.findall(r"'([^']+\.(?:npz|nml))'", call)]
    return []


def test_package_data_is_what_meson_installs() -> None:
    assert installed_data("data") == list(resources.REFERENCE_FILES)
    assert installed_data("scenes") == list(resources.SCENES)
    for name in resources.REFERENCE_FILES:
        path = resources.reference_file(name)
        assert path is not None and path.stat().st_size > 1000, name
    for name in resources.SCENES:
        assert resources.scene_file(name).read_text().lstrip().startswith(("!", "&"))
    assert resources.reference_file("no_such.npz") is None
    with pytest.raises(asph.AsphError, match="carries no scene"):
        resources.scene_file("no_such.nml")


def test_the_stored_references_are_found_as_package_data() -> None:
    from asph.analysis import hdm2d
    from asph.reference.pancake1d import Profile
    from asph.reference.profiles import reference_profile
    ref = reference_profile(1.5)
    assert ref.meta["n_gas"] == 4000          # the stored file, not a 1000-zone computation
    stored = Profile.load(ROOT / "tests" / "data" / "pancake1d_reference_a1.5.npz")
    assert ref.shock_x == stored.shock_x
    assert hdm2d.reference_family(0.0625).b.size == len(hdm2d.FAMILY_B)


def test_every_scene_kind_has_a_figure_entry_point() -> None:
    from asph import figures
    kinds = set(SCHEMA["scene"]["ic"].choices) - {"file"}
    assert kinds | {"pancake2d"} == set(figures.FIGURES)
