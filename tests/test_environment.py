"""The installed environment: the venv imports petsc4py, numba, h5py and mpi4py together,
with Debian's numpy (a pip-installed numpy 2 would break Debian's petsc4py)."""

import json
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


def _numba_cache(**env):
    """(plexem.CACHE_DIR, plexem.source_digest(), numba.config.CACHE_DIR) in a new process
    with NUMBA_CACHE_DIR and PLEXEM_CACHE_DIR removed from the environment, then ``env``."""
    environ = {k: v for k, v in os.environ.items()
               if k not in ("NUMBA_CACHE_DIR", "PLEXEM_CACHE_DIR")}
    environ.update({k: str(v) for k, v in env.items()})
    code = ("import json, plexem, numba; print(json.dumps([plexem.CACHE_DIR and "
            "str(plexem.CACHE_DIR), plexem.source_digest(), numba.config.CACHE_DIR]))")
    out = subprocess.run([sys.executable, "-c", code], env=environ, capture_output=True,
                         text=True, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def test_numba_cache_is_keyed_on_the_sources(tmp_path):
    """Without NUMBA_CACHE_DIR, importing plexem gives numba a cache directory named after
    the digest of every source file, under PLEXEM_CACHE_DIR (default ~/.cache/plexem)."""
    cache, digest, numba_dir = _numba_cache(PLEXEM_CACHE_DIR=tmp_path)
    assert cache == str(tmp_path / f"numba-{digest}")
    assert numba_dir == cache and os.path.isdir(cache)


def test_a_given_numba_cache_dir_is_used_as_it_is(tmp_path):
    """NUMBA_CACHE_DIR set (the README's override, e.g. a directory all ranks share)."""
    cache, _, numba_dir = _numba_cache(NUMBA_CACHE_DIR=tmp_path / "shared")
    assert cache == numba_dir == str(tmp_path / "shared")


def test_an_unwritable_cache_base_leaves_numba_its_default(tmp_path):
    """A cache base that cannot be created (a read-only home on a cluster): numba keeps its
    own default (__pycache__ next to the sources), plexem still imports."""
    blocker = tmp_path / "file"
    blocker.write_text("")
    cache, _, numba_dir = _numba_cache(PLEXEM_CACHE_DIR=blocker / "below")
    assert cache is None and not numba_dir


def test_the_source_digest_changes_with_any_source(tmp_path, monkeypatch):
    import plexem

    package = tmp_path / "package"
    (package / "sub").mkdir(parents=True)
    (package / "a.py").write_text("x = 1\n")
    (package / "sub" / "b.py").write_text("y = 2\n")
    monkeypatch.setattr(plexem, "_PACKAGE_DIR", package)
    digests = [plexem.source_digest()]
    (package / "sub" / "b.py").write_text("y = 3\n")
    digests.append(plexem.source_digest())
    (package / "sub" / "b.py").rename(package / "sub" / "c.py")
    digests.append(plexem.source_digest())
    (package / "notes.txt").write_text("not a source")
    digests.append(plexem.source_digest())
    assert len(set(digests[:3])) == 3 and digests[3] == digests[2]
