"""The scenes' figures (matplotlib, Agg backend: no display needed)."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .analysis import shocktube_exact, shocktube_l1  # noqa: E402
from .scene import Scene  # noqa: E402


def shocktube_figure(scene: Scene, gas: dict[str, np.ndarray], t: float, path: str | Path) -> Path:
    """Density, velocity, pressure and internal energy against x, with the exact solution.

    In 2D and 3D every particle is drawn at its x (the profile should not depend on y, z).
    """
    x = gas["Coordinates"][:, 0]
    vx = gas["Velocities"][:, 0]
    rho = gas["Density"]
    u = gas["InternalEnergy"]
    gamma = scene["hydro"]["gamma"]
    pres = gas.get("Pressure", (gamma - 1.0) * rho * u)
    xs = np.linspace(0.0, scene["box"]["size"][0], 2000)
    ex = shocktube_exact(scene, xs, t)
    err = shocktube_l1(scene, x, rho, vx, pres, t)
    x0 = scene["shocktube"]["x0"]

    fig, axes = plt.subplots(2, 2, figsize=(10, 7), sharex=True)
    panels = [("density", rho, ex["rho"]), ("velocity", vx, ex["u"]),
              ("pressure", pres, ex["p"]), ("internal energy", u, ex["e"])]
    size = 4 if x.size < 2000 else 1
    for ax, (label, values, exact) in zip(axes.ravel(), panels):
        ax.plot(x, values, ".", ms=size, color="C0", label=f"SPH, {x.size} particles", rasterized=True)
        ax.plot(xs, exact, "-", color="k", lw=1, label="exact Riemann solution")
        ax.axvspan(x0 - 0.5, x0 + 0.5, color="0.92", zorder=-1)
        ax.set_ylabel(label)
    for ax in axes[1]:
        ax.set_xlabel("x")
    axes[0, 0].legend(loc="upper right", fontsize=8)
    fig.suptitle(f"{scene.name}: {scene.ndim}D shock tube at t = {t:g}   "
                 f"(L1 in the grey window: rho {err.rho:.2e}, v {err.velocity:.2e}, P {err.pressure:.2e})",
                 fontsize=10)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
