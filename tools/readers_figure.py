"""docs/readers_sod3d.png: the 3D Sod tube's column density drawn by swiftsimio, pynbody and
yt, each opened the way docs/readers.md shows.

    python tools/readers_figure.py [--out docs/readers_sod3d.png]

Runs runs/sod3d.nml at 16 particles per unit length in a 2 x 1 x 1 box to t = 0.2 (about
a minute), then projects the gas density along z over x in [0.5, 1.5], y in [0, 1].
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OVERRIDES = ["shocktube.n_left=16", "box.size=2.0, 1.0, 1.0", "time.t_end=0.2", "time.outputs=0.2"]
X0, X1, Y0, Y1, PIXELS = 0.5, 1.5, 0.0, 1.0, 128


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "readers_sod3d.png")
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    with tempfile.TemporaryDirectory() as tmp:
        sets = [a for item in OVERRIDES for a in ("--set", item)]
        subprocess.run([sys.executable, "-m", "asph", "run", str(ROOT / "runs" / "sod3d.nml"), "--out", tmp,
                        "--force", "--no-figure", "--no-progress", *sets], check=True)
        path = str(Path(tmp) / "snap_000.h5")
        images = {}

        import swiftsimio
        from swiftsimio.visualisation.projection import project_gas
        data = swiftsimio.load(path)
        region = swiftsimio.cosmo_array([X0, X1, Y0, Y1], data.metadata.boxsize.units, comoving=True,
                                        scale_factor=data.metadata.scale_factor, scale_exponent=1)
        images["swiftsimio.load"] = project_gas(data, resolution=PIXELS, project="masses", region=region,
                                                parallel=False).to_physical().value.T

        import pynbody
        sim = pynbody.load(path)
        sim["pos"] -= np.array([(X0 + X1) / 2, (Y0 + Y1) / 2, 0.5])
        images["pynbody.load"] = np.asarray(pynbody.plot.sph.image(sim.gas, qty="rho", width=X1 - X0,
                                                                   resolution=PIXELS, units="g cm**-2",
                                                                   noplot=True, log=False))

        import yt
        from asph.readers import yt_load
        yt.set_log_level(40)
        ds = yt_load(path)
        frb = ds.proj(("gas", "density"), "z").to_frb(width=(X1 - X0, "cm"), resolution=PIXELS,
                                                      center=[(X0 + X1) / 2, (Y0 + Y1) / 2, 0.5])
        images["asph.readers.yt_load"] = frb["gas", "density"].to("g/cm**2").value

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 3, figsize=(9.0, 3.3), constrained_layout=True)
    for ax, (name, image) in zip(axes, images.items()):
        im = ax.imshow(image, origin="lower", extent=(X0, X1, Y0, Y1), vmin=0.1, vmax=1.05, cmap="viridis")
        ax.set_title(name, fontsize=10)
        ax.set_xlabel("x")
    axes[0].set_ylabel("y")
    fig.colorbar(im, ax=axes, shrink=0.85, label="column density along z (code units)")
    fig.suptitle("3D Sod tube at t = 0.2 (2 x 1 x 1 box, 4608 particles), drawn by three readers", fontsize=10)
    fig.savefig(args.out, dpi=72)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
