"""plexem: MPI-parallel PETSc solver for cardiac thermo-electro-mechanics.

Importing plexem sets up numba's on-disk cache (see ``_configure_numba_cache``) before numba
is imported, so import plexem before numba.  PETSc itself is initialised by
``plexem.petsc.init`` (the CLI passes the command line to it).
"""

import hashlib
import os
import pathlib

__version__ = "0.1.0"

_PACKAGE_DIR = pathlib.Path(__file__).resolve().parent


def source_digest():
    """A digest of every Python source file of the package.

    numba's cache is keyed on each file's own timestamp and misses changes in the functions
    a cached function calls from other files; keying the whole cache directory on all the
    sources makes a stale compiled kernel impossible.
    """
    h = hashlib.sha1()
    for path in sorted(_PACKAGE_DIR.rglob("*.py")):
        h.update(str(path.relative_to(_PACKAGE_DIR)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


def _configure_numba_cache():
    if "NUMBA_CACHE_DIR" in os.environ:
        return pathlib.Path(os.environ["NUMBA_CACHE_DIR"])
    base = pathlib.Path(os.environ.get("PLEXEM_CACHE_DIR",
                                       pathlib.Path.home() / ".cache" / "plexem"))
    path = base / ("numba-" + source_digest())
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:  # read-only home on some clusters: numba falls back to __pycache__
        return None
    os.environ["NUMBA_CACHE_DIR"] = str(path)
    return path


CACHE_DIR = _configure_numba_cache()


class DependencyError(ImportError):
    """A required package that pip does not install (petsc4py, mpi4py, h5py) is missing."""


def check_dependencies():
    """Import petsc4py, mpi4py, h5py and numba; fail with a message saying how to install them."""
    problems = []
    for name, hint in [
        ("petsc4py", "Debian: apt-get install python3-petsc4py-real python3-petsc4py and export "
                     "PETSC_DIR=/usr/lib/petscdir/petsc3.18/x86_64-linux-gnu-real; cluster: "
                     "build petsc4py against the site PETSc (see README)"),
        ("mpi4py", "Debian: apt-get install python3-mpi4py; cluster: pip install mpi4py built "
                   "with the MPI that PETSc uses"),
        ("h5py", "Debian: apt-get install python3-h5py-mpi; cluster: h5py built with MPI"),
        ("numba", "pip install numba (with numpy pinned to the numpy petsc4py was built with)"),
    ]:
        try:
            __import__(name)
        except ImportError as exc:
            problems.append(f"  {name}: {exc}\n    install: {hint}")
    if problems:
        raise DependencyError("plexem cannot import its dependencies:\n" + "\n".join(problems))
    from petsc4py import PETSc  # noqa: F401  (fails here on a numpy ABI mismatch)
    return True
