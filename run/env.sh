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
# OpenBLAS chooses its kernels by the CPU model; a virtual machine that reports a generic
# one ("Intel(R) Xeon(R) Processor", as CI's do) gets its SSE3 fallback, Prescott: dgemm at
# 9-12 GFlop/s instead of 41 with the AVX-512 kernels, and MUMPS factorisations 2.3-2.9
# times slower (docs/benchmarks.md).  Unless set, name the kernels the CPU's
# flags allow (all AVX-512 sets OpenBLAS's SkylakeX kernels use, else AVX2 + FMA).
if [ -z "${OPENBLAS_CORETYPE:-}" ] && [ -r /proc/cpuinfo ]; then
  _flags=" $(grep -m1 '^flags' /proc/cpuinfo || true) "
  _core=SkylakeX
  for _f in avx512f avx512cd avx512bw avx512dq avx512vl; do
    case $_flags in *" $_f "*) ;; *) _core= ;; esac
  done
  if [ -z "$_core" ]; then
    case $_flags in *" avx2 "*" fma "*|*" fma "*" avx2 "*) _core=Haswell ;; esac
  fi
  [ -n "$_core" ] && export OPENBLAS_CORETYPE=$_core
  unset _flags _core _f
fi
export PATH="$PLEXEM_ROOT/.venv/bin:$PATH"
