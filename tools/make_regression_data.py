"""Regenerate the engine's stored regression profiles (tests/regression/):

    .venv/bin/python tools/make_regression_data.py

Runs runs/pancake1d.nml with SPH and with ASPH at N_gas = 64 to a/a_c = 1.5 and stores
the gas (ordered by particle id) in tests/data/pancake1d_engine_<method>_n64.npz.  These
are regression data made by the engine itself: they catch a change that moves the answer,
while tests/physics/test_pancake1d.py judges the answer against the independent
reference solver.  Regenerate only after a change whose effect on the pancake was checked.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from asph.driver import Run
from asph.scene import Scene
from asph.study import method_overrides

ROOT = Path(__file__).resolve().parents[1]
A_END = "0.21428571428571427"


def run(method: str, n: int = 64):
    scene = Scene.read(ROOT / "runs" / "pancake1d.nml",
                       method_overrides(method, 1) + [f"zeldovich.n_side={n}", f"time.outputs={A_END}"])
    r = Run(scene)
    result = r.evolve(None, progress=False, figure=False)
    gas = result.final_gas
    order = np.argsort(gas.ids)
    data = {"x": gas.x[order, 0], "v": gas.v[order, 0], "rho": gas.rho[order], "u": gas.u[order],
            "h": gas.h[order], "steps": result.steps}
    r.close()
    return data


def main() -> None:
    for method in ("sph", "asph"):
        data = run(method)
        path = ROOT / "tests" / "data" / f"pancake1d_engine_{method}_n64.npz"
        np.savez(path, command=np.array("python tools/make_regression_data.py"), **data)
        print(f"wrote {path} ({data['steps']} steps)")


if __name__ == "__main__":
    main()
