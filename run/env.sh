# Sourced by run/install, run/demo and run/test: the environment plexem runs in on Debian.
# shellcheck shell=bash
PLEXEM_ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
export PLEXEM_ROOT
# Debian's petsc4py lives under its PETSc build; python3-petsc4py's .pth file finds it there.
export PETSC_DIR=${PETSC_DIR:-/usr/lib/petscdir/petsc3.18/x86_64-linux-gnu-real}
# Open MPI refuses root and more ranks than cores unless told; CI runs as root on 2 cores.
export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1
export OMPI_MCA_rmaps_base_oversubscribe=1
# Containers rarely have a working shared-memory transport for vader's CMA: fall back quietly.
export OMPI_MCA_btl_vader_single_copy_mechanism=none
# One thread per rank: ranks already fill the cores.
export OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 NUMBA_NUM_THREADS=1
export PATH="$PLEXEM_ROOT/.venv/bin:$PATH"
