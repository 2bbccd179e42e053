"""The installed environment: the venv imports petsc4py, numba, h5py and mpi4py together,
with Debian's numpy (a pip-installed numpy 2 would break Debian's petsc4py)."""

import os
import subprocess
import sys

from helpers import ROOT


def test_venv_imports_the_stack():
    code = ("import petsc4py, sys; petsc4py.init(sys.argv); from petsc4py import PETSc; "
            "import numba, h5py, mpi4py, numpy, gmsh, meshio; "
            "print(numpy.__file__); print(PETSc.Sys.getVersion()); "
            "print(PETSc.Sys.hasExternalPackage('mumps'), PETSc.Sys.hasExternalPackage('hypre'))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.split("\n")
    if os.path.isdir(os.path.join(ROOT, ".venv")) and sys.prefix.startswith(ROOT):
        # Debian's numpy (from the system site packages), not a pip copy inside the venv.
        assert not out[0].startswith(sys.prefix), out[0]
    assert out[2] == "True True", "PETSc without MUMPS or hypre"


def test_plexem_reports_missing_dependencies_clearly():
    import plexem

    assert plexem.check_dependencies()
    code = ("import sys; sys.modules['h5py'] = None; import plexem\n"
            "try:\n    plexem.check_dependencies()\n"
            "except plexem.DependencyError as e:\n    print(e)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True).stdout
    assert "h5py" in out and "python3-h5py-mpi" in out


def test_numba_cache_is_keyed_on_the_sources():
    import plexem

    assert plexem.CACHE_DIR is None or plexem.source_digest() in str(plexem.CACHE_DIR)
