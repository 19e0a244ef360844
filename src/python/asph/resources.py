"""The package's data: files installed with it (meson.build, `install_data`), so that an
installed wheel works without a source checkout.

* stored reference profiles: the 1D pancake reference at a/a_c = 0.5, 1, 1.5, 3 (4000 zones)
  and the family at the HDM gas fraction (tests/data of the repository, which is where they
  are regenerated; docs/reference-pancake1d.md, docs/hdm2d.md);
* the scenes the benchmarks and the stability suite run (copies of the repository's runs/).

In an editable install these resolve to the repository's files; in a wheel to the copies
installed in asph/data/.
"""
from __future__ import annotations

from importlib import resources
from pathlib import Path

from . import AsphError

#: What meson.build installs into asph/data/ (tests/unit/test_package.py checks the two agree)
REFERENCE_FILES = ("pancake1d_reference_a0.5.npz", "pancake1d_reference_a1.0.npz", "pancake1d_reference_a1.5.npz",
                   "pancake1d_reference_a3.0.npz", "pancake1d_family_omega_b0.0625.npz")
SCENES = ("pancake1d.nml", "pancake2d_tilted.nml", "sedov2d.nml", "hdm2d.nml", "hdm2d_small.nml")


def _data(*parts: str) -> Path | None:
    node = resources.files("asph").joinpath("data", *parts)
    return Path(str(node)) if node.is_file() else None


def reference_file(name: str) -> Path | None:
    """A stored reference file by name, or None where the package has none."""
    return _data(name)


def scene_file(name: str) -> Path:
    """A scene of runs/ that the package carries (SCENES)."""
    path = _data("scenes", name)
    if path is None:
        raise AsphError(f"the package carries no scene '{name}' (it has {', '.join(SCENES)})")
    return path
