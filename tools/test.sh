#!/usr/bin/env bash
# The test suite: pytest on one rank, then the MPI tests under mpirun -np 2.
set -euo pipefail
cd "$(dirname "$0")/.."
export PATH="$PWD/.venv/bin:$PATH"
export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1
export OMPI_MCA_rmaps_base_oversubscribe=1
# the readers extra is part of the install (tools/install.sh): a missing reader fails here, not skips
export ASPH_REQUIRE_READERS=1
.venv/bin/python -m pytest -q -p no:cacheprovider --color=no "$@"
# tests/mpi skip on one rank (a comparison with itself); ASPH_MPI_RANKS makes a wrong rank count an
# error, and pytest exits non-zero if they collect nothing.
ASPH_MPI_RANKS=2 timeout 900 mpirun -np 2 -x ASPH_MPI_RANKS .venv/bin/python -m pytest -q -p no:cacheprovider --color=no tests/mpi
