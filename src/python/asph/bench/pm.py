"""`asph bench --pm`: the cost of one PM force computation against the bare FFTs it needs.

For each case (2D: 1024^2 mesh, 512^2 particles; 3D: 128^3 mesh, 128^3 particles; `--quick`:
smaller), a lattice of particles with random sub-spacing displacements is handed to the PM
solver (asph_pm through asph._engine.asph_pm_api), each rank a contiguous block of the
particle list.  Reported per force computation (best of `repeat` x 5 calls, maximum over
ranks): the wall time of the call and its phases (CIC assignment, FFTs, Green's function +
gradient, CIC interpolation, communication: particle routing and ghost planes), and the
time of one bare FFTW forward + backward transform pair of the same mesh with the same
plans, measured in the same run.  The ratio force / transforms is the figure of merit
(target: 1.3).  Particle order matters for CIC (cache misses): 'cell' sorts the particles
by mesh cell (slab axis slowest, x fastest, as the mesh is stored), 'random' shuffles them.
Every case is measured with CIC (the default) and with TSC (`&pm assignment = 'tsc'`: 3^D
mesh points per particle instead of 2^D), one row each.

Under MPI (`mpirun -np 2 python -m asph bench --pm`) the slabs are FFTW-MPI's and the
particles are routed to them by the solver.
"""
from __future__ import annotations

import time
from typing import Any

import numpy as np

CASES = [("2D", 2, 1024, 512), ("3D", 3, 128, 128)]
QUICK = [("2D", 2, 256, 128), ("3D", 3, 32, 32)]
CALLS = 5


def _particles(ndim: int, n_side: int, n_mesh: int, order: str, seed: int = 7) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    axis = (np.arange(n_side) + 0.5) / n_side
    grid = np.meshgrid(*([axis] * ndim), indexing="ij")
    x = np.stack([g.ravel() for g in grid], axis=1)
    x = np.mod(x + rng.uniform(-0.3, 0.3, x.shape) / n_side, 1.0)
    if order == "cell":
        cell = np.floor(x * n_mesh).astype(np.int64)
        key = np.zeros(x.shape[0], dtype=np.int64)
        for d in reversed(range(ndim)):          # last coordinate (the slab axis) slowest
            key = key * n_mesh + cell[:, d]
        x = x[np.argsort(key, kind="stable")]
    else:
        x = x[rng.permutation(x.shape[0])]
    m = np.full(x.shape[0], 1.0 / x.shape[0])
    return x, m


ASSIGNMENTS = (("cic", 0), ("tsc", 1))       # pm_api_create's assignment argument


def measure(api: Any, comm: Any, ndim: int, n_mesh: int, n_side: int, order: str, repeat: int,
            assignment: int = 0) -> dict[str, float]:
    def check(ierr: int) -> None:
        if ierr != 0:
            raise RuntimeError(api.pm_api_error_message().decode().strip())

    x, m = _particles(ndim, n_side, n_mesh, order)
    n = x.shape[0]
    rank, size = comm.Get_rank(), comm.Get_size()
    lo, hi = rank * n // size, (rank + 1) * n // size
    xf = np.asfortranarray(x[lo:hi].T)
    mf = np.ascontiguousarray(m[lo:hi])
    acc = np.zeros_like(xf, order="F")            # reused: no new output array per call
    check(api.pm_api_create(comm.py2f(), ndim, n_mesh, 1.0, 4, assignment=assignment))
    try:
        check(api.pm_api_accelerations_into(xf, mf, acc))   # warm-up (first touch)
        best: dict[str, float] | None = None
        names = api.pm_api_phase_names().decode().split()
        for _ in range(max(1, repeat) * CALLS):
            api.pm_api_timers_reset()
            comm.Barrier()
            t0 = time.perf_counter()
            ierr = api.pm_api_accelerations_into(xf, mf, acc)
            wall = comm.allreduce(time.perf_counter() - t0, op=_max_op())
            check(ierr)
            seconds, _ = api.pm_api_timers()
            mine = np.ascontiguousarray(seconds[: len(names)], dtype=np.float64)
            phases = np.empty_like(mine)
            comm.Allreduce(mine, phases, op=_max_op())
            row = {"wall": float(wall), **{k: float(v) for k, v in zip(names, phases)}}
            if best is None or row["wall"] < best["wall"]:   # the phases of the fastest call
                best = row
        fft_pair, ierr = api.pm_api_time_transforms(max(3, CALLS))
        check(ierr)
    finally:
        api.pm_api_destroy()
    assert best is not None
    best["transforms"] = float(fft_pair)
    best["particles"] = float(n)
    return best


def _max_op() -> Any:
    from mpi4py import MPI
    return MPI.MAX


def main(quick: bool = False, repeat: int = 1) -> int:
    from mpi4py import MPI

    from .. import _engine
    api = _engine.asph_pm_api
    comm = MPI.COMM_WORLD
    rank, size = comm.Get_rank(), comm.Get_size()
    if rank == 0:
        print(f"asph bench --pm ({'quick' if quick else 'full'}; {size} rank(s); ms per PM force computation, "
              "maximum over ranks)")
        header = (f"{'case':4} {'mesh':>6} {'particles':>9} {'order':>6} {'kernel':>6} {'force':>8} "
                  f"{'assign':>7} {'fft':>7} {'green+grad':>10} {'interp':>7} {'comm':>7} {'bare FFTs':>9} {'ratio':>6}")
        print(header)
        print("-" * len(header))
    for label, ndim, n_mesh, n_side in (QUICK if quick else CASES):
        for order in ("cell", "random"):
            for kernel, assignment in ASSIGNMENTS:
                r = measure(api, comm, ndim, n_mesh, n_side, order, repeat, assignment)
                if rank == 0:
                    ms = {k: 1e3 * v for k, v in r.items() if k != "particles"}
                    print(f"{label:4} {n_mesh:>4}^{ndim} {int(r['particles']):9d} {order:>6} {kernel:>6} "
                          f"{ms['wall']:8.2f} "
                          f"{ms['assign']:7.2f} {ms['fft']:7.2f} {ms['green_grad']:10.2f} {ms['interp']:7.2f} "
                          f"{ms['comm']:7.2f} {ms['transforms']:9.2f} {r['wall'] / r['transforms']:6.2f}")
    if rank == 0:
        print("force: wall time of one pm_accelerations call; fft includes FFTW-MPI's transposes; bare FFTs: one "
              "forward + backward pair of the same plans; ratio = force / bare FFTs (target 1.3)")
    return 0
