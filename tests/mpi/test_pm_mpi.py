"""The PM solver on several ranks gives the serial result (src/fortran/gravity/asph_pm.f90).

Run:
  OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1 timeout 300 \
    mpirun -np 2 python -m pytest tests/mpi/test_pm_mpi.py -p no:cacheprovider --color=no -q
(also fine on 1 rank, and on 4 with --oversubscribe).  The serial reference is computed in
the test itself on COMM_SELF (every rank, all particles); the parallel run gives each rank an
arbitrary subset.  Every rank reaches every collective: checks are reduced over ranks before
asserting, so a failure on one rank does not hang the others.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np
import pytest
from mpi4py import MPI

WORLD = MPI.COMM_WORLD
RANK, SIZE = WORLD.Get_rank(), WORLD.Get_size()


def load_engine():
    if os.environ.get("ASPH_ENGINE_DIR"):      # e.g. a -Dchecks=true build directory
        sys.path.insert(0, os.environ["ASPH_ENGINE_DIR"])
        import _engine  # type: ignore[import-not-found]
        return _engine
    try:
        from asph import _engine  # type: ignore[attr-defined]
    except ImportError:
        builddir = Path(__file__).resolve().parents[2] / "builddir"
        if str(builddir) not in sys.path:
            sys.path.insert(0, str(builddir))
        import _engine  # type: ignore[import-not-found]
    return _engine


API = load_engine().asph_pm_api


def check(ierr):
    if ierr != 0:
        raise RuntimeError(f"PM error {ierr}: {API.pm_api_error_message().decode().strip()}")


def mesh_shape(ndim, n):
    return tuple(n if d < ndim else 1 for d in range(3))


def run_pm(comm, ndim, n, order, x, m, assignment=0):
    """(acc (n, ndim), pot (n,), potential mesh, density mesh) for this rank's particles.
    assignment: 0 CIC, 1 TSC."""
    check(API.pm_api_create(comm.py2f(), ndim, n, 1.0, order, assignment=assignment))
    try:
        pad = len(m) == 0           # f2py refuses zero-size arrays: one massless particle
        xf = np.asfortranarray(x.T) if not pad else np.zeros((ndim, 1), order="F")
        mf = np.ascontiguousarray(m, float) if not pad else np.zeros(1)
        acc, pot, ierr = API.pm_api_accelerations_potential(xf, mf)
        check(ierr)
        phi, ierr = API.pm_api_potential_mesh(*mesh_shape(ndim, n))
        check(ierr)
        rho, ierr = API.pm_api_density_mesh(xf, mf, *mesh_shape(ndim, n))
        check(ierr)
        layout = API.pm_api_layout()
    finally:
        API.pm_api_destroy()
    acc, pot = np.array(acc.T), np.array(pot)
    if pad:
        acc, pot = acc[:0], pot[:0]
    return acc, pot, phi, rho, layout


def particles(ndim, n, npart, seed):
    rng = np.random.default_rng(seed)          # the same on every rank
    x = rng.uniform(0.0, 1.0, (npart, ndim))
    # a few exactly on mesh planes and slab edges, and clouds straddling the periodic edge
    delta = 1.0 / n
    k = np.arange(min(npart, 3 * n)) % n
    x[: k.size, -1] = k * delta
    x[k.size: k.size + 5, -1] = 1.0 - 0.3 * delta
    m = rng.uniform(0.2, 1.0, npart)
    return x, m


def holders(npart, how, seed):
    rng = np.random.default_rng(seed + 1)
    if how == "random":
        return rng.integers(0, SIZE, npart)
    if how == "rank0":                          # the other ranks hold nothing
        return np.zeros(npart, int)
    if how == "last":
        return np.full(npart, SIZE - 1)
    raise ValueError(how)


def world_max(value):
    return WORLD.allreduce(float(value), op=MPI.MAX)


CASES = [
    # ndim, N, gradient order, particles, who holds them
    (1, 32, 4, 300, "random"),
    (1, 15, 2, 200, "rank0"),
    (2, 32, 4, 800, "random"),
    (2, 15, 4, 500, "last"),         # N not divisible by the rank count
    (2, 5, 2, 300, "random"),        # thin slabs (4 ranks: 2, 2, 1, 0 planes)
    (2, 6, 4, 300, "rank0"),         # 4 ranks: one slab empty, slabs thinner than the stencil
    (3, 16, 4, 1500, "random"),
    (3, 9, 2, 700, "random"),
    (3, 5, 4, 400, "last"),
]


def slab_holders(x, n):
    """Each particle on the rank owning the slab plane floor(x_last/Delta) (the engine's slab
    ownership), 1D: random."""
    check(API.pm_api_create(WORLD.py2f(), x.shape[1], n, 1.0, 4))
    try:
        layout = API.pm_api_layout()
    finally:
        API.pm_api_destroy()
    starts = WORLD.allgather(int(layout[2]) if layout[1] > 0 else n)
    plane = np.floor(np.mod(x[:, -1], 1.0) * n).astype(int) % n
    owner = np.zeros(len(x), int)
    for r, st in enumerate(starts):
        if st < n:
            owner[plane >= st] = r if x.shape[1] >= 2 else 0
    return owner


TSC_CASES = [
    # ndim, N, gradient order, particles, who holds them
    (1, 32, 4, 300, "random"),
    (2, 32, 4, 800, "random"),
    (2, 32, 2, 800, "slab"),
    (2, 15, 4, 500, "last"),
    (2, 5, 2, 300, "random"),        # 4 ranks: 2, 2, 1, 0 planes: a cloud spans 3 owners
    (2, 6, 4, 300, "slab"),
    (3, 16, 4, 1500, "slab"),
    (3, 9, 2, 700, "random"),
    (3, 5, 4, 400, "rank0"),
]


@pytest.mark.parametrize("ndim,n,order,npart,how,assignment", [c + (0,) for c in CASES] + [c + (1,) for c in TSC_CASES])
def test_parallel_equals_serial(ndim, n, order, npart, how, assignment):
    x, m = particles(ndim, n, npart, seed=100 * ndim + n)
    ref_acc, ref_pot, ref_phi, ref_rho, _ = run_pm(MPI.COMM_SELF, ndim, n, order, x, m, assignment)
    if how == "slab":
        mine = slab_holders(x, n) == RANK
    else:
        mine = holders(npart, how, seed=n) == RANK
    acc, pot, phi, rho, layout = run_pm(WORLD, ndim, n, order, x[mine], m[mine], assignment)

    scale = np.abs(ref_acc).max()
    err_acc = world_max(np.abs(acc - ref_acc[mine]).max(initial=0.0) / scale)
    err_pot = world_max(np.abs(pot - ref_pot[mine]).max(initial=0.0) / np.abs(ref_pot).max())
    err_phi = world_max(np.abs(phi - ref_phi).max() / np.abs(ref_phi).max())
    err_rho = world_max(np.abs(rho - ref_rho).max() / np.abs(ref_rho).max())
    # together the ranks returned every particle once; total momentum vanishes
    count = WORLD.allreduce(int(mine.sum()))
    ptot = WORLD.allreduce((m[mine][:, None] * acc).sum(0))
    pscale = (m[:, None] * np.abs(ref_acc)).sum(0)
    nplanes = WORLD.allreduce(int(layout[1]))
    if RANK == 0:
        print(f"{['CIC', 'TSC'][assignment]} {ndim}D N={n} order {order} {how}: acc {err_acc:.1e} pot {err_pot:.1e} "
              f"phi mesh {err_phi:.1e} rho mesh {err_rho:.1e} on {SIZE} ranks")
    assert count == npart
    assert err_acc < 1e-12
    assert err_pot < 1e-12
    assert err_phi < 1e-12
    assert err_rho < 1e-12
    assert np.all(np.abs(ptot) < 1e-13 * pscale)
    assert nplanes == (n if ndim >= 2 else SIZE)   # slabs cover the mesh (1D: replicated)
    assert rho.sum() * (1.0 / n) ** ndim == pytest.approx(m.sum(), rel=1e-13)


def test_error_on_one_rank_reaches_all():
    """A NaN position on the last rank: every rank gets ierr != 0, nobody hangs."""
    check(API.pm_api_create(WORLD.py2f(), 2, 8, 1.0, 4))
    try:
        x = np.asfortranarray(np.full((2, 3), 0.25))
        if RANK == SIZE - 1:
            x[0, 1] = np.nan
        _, ierr = API.pm_api_accelerations(x, np.ones(3))
        msg = API.pm_api_error_message().decode()
        ierrs = WORLD.allgather(int(ierr))
        # and the solver still works afterwards
        acc, ierr2 = API.pm_api_accelerations(np.asfortranarray(np.full((2, 3), 0.25)), np.ones(3))
        ok2 = WORLD.allreduce(int(ierr2), op=MPI.MAX)
    finally:
        API.pm_api_destroy()
    assert all(e != 0 for e in ierrs)
    assert ("not finite" in msg) if RANK == SIZE - 1 else ("another rank" in msg or SIZE == 1)
    assert ok2 == 0
