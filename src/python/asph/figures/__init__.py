"""The scenes' figures (matplotlib, Agg backend: no display needed): one entry point per
scene kind, registered in FIGURES and chosen by scene_kind; `asph run` draws the scene's
figure through draw() (driver.Run.figure).

* :mod:`.plots`: shock tubes, Noh, Sedov, Zel'dovich and linear growth, the H ellipses;
* :mod:`.pancake1d`: Paper I's Fig. 1 over several runs and the error table;
* :mod:`.pancake2d`: the 2D pancake's profile along its normal and its particles;
* :mod:`.hdm2d`: the 2D HDM universe's Figs. 3-5, P(k) and the numbers JSON.

A new kind of scene registers its entry point here, `(FigureInput) -> Path | None`.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from ..scene import Scene


@dataclass
class FigureInput:
    """What a scene's figure is drawn from: the resolved scene, the output directory, the
    final time (scale factor with expansion), the snapshots written and the final gas as
    snapshot datasets (a callable: gathered only by the figures that draw it)."""

    scene: Scene
    out: Path
    time: float
    snapshots: list[Path]
    gas: Callable[[], dict[str, np.ndarray]]

    @property
    def path(self) -> Path:
        return self.out / f"{self.scene.name}.png"


def scene_kind(scene: Scene) -> str:
    """The registry's key: the scene's ic, except that a 2D Zel'dovich pancake with gas is
    'pancake2d' (its figures are the profile along the normal, not the phase space)."""
    ic = scene["scene"]["ic"]
    if ic == "zeldovich" and scene.ndim == 2 and scene["physics"]["hydro"] != "none":
        return "pancake2d"
    return ic


def draw_shocktube(f: FigureInput) -> Path:
    """The profiles against the exact solution; with 2D ASPH also the smoothing ellipses
    around the interface (where the kernels deform)."""
    from ..ic.shocktube import tube_geometry
    from . import plots
    scene = f.scene
    figure = plots.shocktube_figure(scene, f.gas(), f.time, f.path)
    if scene.ndim == 2 and scene["physics"]["hydro"] == "asph" and f.snapshots:
        normal, _ = tube_geometry(scene)
        size = np.asarray(scene["box"]["size"][:2])
        # the interface's point nearest the box centre: x0 n + (I - n n^T) size/2
        centre = scene["shocktube"]["x0"] * normal + (np.eye(2) - np.outer(normal, normal)) @ (size / 2)
        half = 0.1 * min(size)
        region = (centre[0] - half, centre[0] + half, centre[1] - half, centre[1] + half)
        plots.ellipses_figure(f.snapshots[-1], f.out / f"{scene.name}_ellipses.png", region)
    return figure


def draw_noh(f: FigureInput) -> Path:
    from . import plots
    return plots.noh_figure(f.scene, f.gas(), f.time, f.path)


def draw_sedov(f: FigureInput) -> Path:
    from . import plots
    data = f.gas()
    if f.snapshots:     # the last snapshot holds the bins
        from ..snapshot import read_snapshot
        data = {k: np.asarray(v) for k, v in read_snapshot(f.snapshots[-1]).gas.items()}
    return plots.sedov_figure(f.scene, data, f.time, f.path)


def draw_pancake2d(f: FigureInput) -> Path | None:
    from . import pancake2d as figs   # the profile along the normal, the particles
    return figs.figures(f.scene, f.snapshots, f.out)


def draw_hdm2d(f: FigureInput) -> Path | None:
    from . import hdm2d as figs       # Figs. 3-5, P(k), the numbers JSON
    return figs.figures(f.scene, f.snapshots, f.out)


def draw_zeldovich(f: FigureInput) -> Path:
    from . import plots
    return plots.zeldovich_figure(f.scene, f.snapshots, f.path)


def draw_linear_mode(f: FigureInput) -> Path:
    from . import plots
    return plots.growth_figure(f.scene, f.snapshots, f.path)


#: scene kind (scene_kind) -> its figure's entry point
FIGURES: dict[str, Callable[[FigureInput], Path | None]] = {
    "shocktube": draw_shocktube,
    "noh": draw_noh,
    "sedov": draw_sedov,
    "pancake2d": draw_pancake2d,
    "gaussian_field": draw_hdm2d,
    "zeldovich": draw_zeldovich,
    "linear_mode": draw_linear_mode,
}


def draw(f: FigureInput) -> Path | None:
    """The scene's figure, or None for a kind without one (e.g. ic = 'file')."""
    entry = FIGURES.get(scene_kind(f.scene))
    return None if entry is None else entry(f)
