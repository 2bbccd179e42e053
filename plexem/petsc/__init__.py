"""PETSc initialisation and the few low-level bindings plexem needs.

``init(argv)`` initialises petsc4py with the command line (so every ``-option`` reaches
the options database) exactly once.  ``mat_set_values_local`` is PETSc's
MatSetValuesLocal as a numba external function, so compiled assembly loops insert element
matrices without returning to Python.  The symbol is resolved by name when a compiled
function is loaded, which keeps numba's on-disk cache valid across processes.

``aij_blocks`` and ``CSRArrays`` give zero-copy numpy views of the CSR arrays of the local
blocks of an assembled seqaij/mpiaij matrix (public C API through ctypes: petsc4py 3.18 wraps
neither MatSeqAIJGetArray nor MatMPIAIJGetSeqAIJ), so compiled loops can add element matrices
straight into the values of a matrix whose nonzero pattern is already fixed.
"""

import ctypes
import functools
import os
import sys

import numpy as np

_initialised = False


def init(argv=None):
    """Initialise petsc4py with ``argv`` (default: sys.argv); later calls are no-ops."""
    global _initialised
    if not _initialised:
        # Scotch (PETSc's partitioner here, MUMPS's orderings) maps with threads whose
        # results depend on their timing; MPI ranks already fill the cores.
        os.environ.setdefault("SCOTCH_PTHREAD_NUMBER", "1")
        import petsc4py

        if "petsc4py.PETSc" not in sys.modules:
            petsc4py.init(sys.argv if argv is None else argv)
        _initialised = True
    from petsc4py import PETSc

    return PETSc


def _mapped_libraries(part):
    """Paths of the shared libraries loaded in this process whose name contains ``part``."""
    found = []
    try:
        with open("/proc/self/maps") as maps:
            for line in maps:
                name = line.split()[-1]
                if part in os.path.basename(name) and ".so" in name and name not in found:
                    found.append(name)
    except OSError:
        pass
    return found


def libpetsc_path():
    """Path of the libpetsc shared library that petsc4py loaded (read from the process map)."""
    init()
    mapped = _mapped_libraries("libpetsc")
    if mapped:
        return mapped[0]
    import ctypes.util

    path = ctypes.util.find_library("petsc")
    if path is None:
        raise RuntimeError("cannot locate the libpetsc shared library petsc4py uses")
    return path


@functools.cache
def libpetsc():
    """The libpetsc petsc4py loaded, through ctypes (opened once), for the few calls
    petsc4py does not wrap."""
    return ctypes.CDLL(libpetsc_path())


def reset_scotch_random():
    """Reset the pseudo-random generators of the Scotch libraries PETSc loaded, so that the
    next PT-Scotch partition depends on its graph only, provided Scotch runs one thread
    (init sets SCOTCH_PTHREAD_NUMBER=1).  Scotch keeps one generator per process: without
    the reset, the same mesh partitioned twice in one process is cut differently (a box
    split across x, then across y); without the single thread, too."""
    init()
    for path in _mapped_libraries("scotch"):
        lib = ctypes.CDLL(path)
        if hasattr(lib, "SCOTCH_randomReset"):
            lib.SCOTCH_randomReset()


def check_error(err, what):
    """Raise if a PETSc C call (through ctypes) returned a nonzero error code."""
    if err:
        raise RuntimeError(f"{what} failed with PETSc error {err}")


def int_ctype():
    """The ctypes type of PetscInt."""
    return ctypes.c_int64 if np.dtype(init().IntType).itemsize == 8 else ctypes.c_int32


def _bind():
    PETSc = init()
    import llvmlite.binding as llb
    from numba import types

    llb.load_library_permanently(libpetsc_path())
    int_t = types.int64 if np.dtype(PETSc.IntType).itemsize == 8 else types.int32
    if np.dtype(PETSc.ScalarType) != np.float64:
        raise RuntimeError("plexem needs a real, double-precision PETSc build")
    setvals = types.ExternalFunction(
        "MatSetValuesLocal",
        types.int32(types.voidptr, int_t, types.CPointer(int_t), int_t, types.CPointer(int_t),
                    types.CPointer(types.float64), types.int32))
    return setvals, np.dtype(PETSc.IntType)


_bound = {}


def __getattr__(name):
    """Bind lazily (PEP 562): PETSc must be initialised with the real argv first."""
    if name in ("mat_set_values_local", "IntType", "ADD_VALUES"):
        if not _bound:
            _bound["mat_set_values_local"], _bound["IntType"] = _bind()
            _bound["ADD_VALUES"] = int(init().InsertMode.ADD_VALUES)
        return _bound[name]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


_registered = set()


def register_imex_euler():
    """Register TSARKIMEX type "ars111": the IMEX Euler scheme of the paper (eqs. (3.3)).

    Stage 1 is explicit (Y1 = U_n), stage 2 solves Y2 = U_n + h F_I(Y2) + h G(Y1) and
    U_{n+1} = Y2: backward Euler for the stiff part, forward Euler for the non-stiff part,
    one implicit solve per step.  (PETSc's 1BEE is different: a full backward Euler step for
    the error estimate plus two IMEX half steps, three implicit solves per step.)  Uses the
    public TSARKIMEXRegister through ctypes: petsc4py does not wrap it.
    """
    if "ars111" in _registered:
        return "ars111"
    lib = libpetsc()
    dbl = ctypes.POINTER(ctypes.c_double)
    arrays = [np.ascontiguousarray(a, dtype=np.float64) for a in (
        [[0.0, 0.0], [0.0, 1.0]],   # At: implicit tableau
        [0.0, 1.0],                 # bt
        [[0.0, 0.0], [1.0, 0.0]],   # A: explicit tableau
        [1.0, 0.0])]                # b: U_{n+1} = Y2 (stiffly accurate)
    ptr = [a.ctypes.data_as(dbl) for a in arrays]
    pint = int_ctype()
    err = lib.TSARKIMEXRegister(b"ars111", pint(1), pint(2), ptr[0], ptr[1], None, ptr[2],
                                ptr[3], None, None, None, pint(0), None, None)
    check_error(err, "TSARKIMEXRegister")
    _registered.add("ars111")
    return "ars111"


def dm_mat_type(dm):
    """The matrix type DMCreateMatrix would use for ``dm`` (DMGetMatType: DMSetMatType's,
    or -dm_mat_type through DMSetFromOptions; default aij).  petsc4py 3.18 has no getter."""
    lib = _aij()
    name = ctypes.c_char_p()
    check_error(lib["DMGetMatType"](dm.handle, ctypes.byref(name)), "DMGetMatType")
    return name.value.decode()


# -- direct access to AIJ matrices --------------------------------------------------------
_aij_lib = {}


def _aij():
    """libpetsc with the prototypes of the AIJ accessors (bound once)."""
    if not _aij_lib:
        lib = libpetsc()
        pint = int_ctype()
        ptr, pp = ctypes.c_void_p, ctypes.POINTER(ctypes.c_void_p)
        protos = {
            "MatGetNonzeroState": [ptr, ctypes.POINTER(ctypes.c_int64)],
            "MatMPIAIJGetSeqAIJ": [ptr, pp, pp, pp],
            "MatGetSize": [ptr, ctypes.POINTER(pint), ctypes.POINTER(pint)],
            # (mat, shift, symmetric, inodecompressed, n, ia, ja, done); PetscBool is an enum
            "MatGetRowIJ": [ptr, pint, ctypes.c_int, ctypes.c_int, ctypes.POINTER(pint), pp,
                            pp, ctypes.POINTER(ctypes.c_int)],
            "MatRestoreRowIJ": [ptr, pint, ctypes.c_int, ctypes.c_int, ctypes.POINTER(pint),
                                pp, pp, ctypes.POINTER(ctypes.c_int)],
            "MatSeqAIJGetArray": [ptr, pp],
            "MatSeqAIJRestoreArray": [ptr, pp],
            "DMGetMatType": [ptr, ctypes.POINTER(ctypes.c_char_p)],
        }
        for name, args in protos.items():
            fn = getattr(lib, name)
            fn.argtypes = args
            fn.restype = ctypes.c_int
            _aij_lib[name] = fn
        _aij_lib["int"] = pint
    return _aij_lib


def _int_view(address, n):
    """Zero-copy PetscInt array of length n at ``address`` (read-only for the caller)."""
    pint = _aij()["int"]
    if n == 0 or not address:
        return np.zeros(0, dtype=init().IntType)
    return np.ctypeslib.as_array(ctypes.cast(address, ctypes.POINTER(pint)), shape=(n,))


def nonzero_state(mat):
    """PETSc's nonzero state of ``mat``: it changes whenever the nonzero pattern changes."""
    state = ctypes.c_int64()
    check_error(_aij()["MatGetNonzeroState"](mat.handle, ctypes.byref(state)), "MatGetNonzeroState")
    return state.value


def aij_blocks(mat):
    """(diagonal block handle, off-diagonal block handle or None, garray) of an assembled
    seqaij or mpiaij ``mat``.

    garray (a zero-copy view, valid while the nonzero pattern is unchanged) maps the
    compressed columns of the off-diagonal block to global columns, sorted; empty for seqaij.
    """
    kind = mat.getType()
    if kind == "seqaij":
        return mat.handle, None, np.zeros(0, dtype=init().IntType)
    if kind != "mpiaij":
        raise TypeError(f"no direct access to matrices of type {kind}")
    lib = _aij()
    ad, ao, colmap = ctypes.c_void_p(), ctypes.c_void_p(), ctypes.c_void_p()
    check_error(lib["MatMPIAIJGetSeqAIJ"](mat.handle, ctypes.byref(ad), ctypes.byref(ao),
                                          ctypes.byref(colmap)), "MatMPIAIJGetSeqAIJ")
    m, n = lib["int"](), lib["int"]()
    check_error(lib["MatGetSize"](ao, ctypes.byref(m), ctypes.byref(n)), "MatGetSize")
    return ad.value, ao.value, _int_view(colmap.value, n.value)


class CSRArrays:
    """``with CSRArrays(handle) as (ia, ja, a):`` zero-copy views of a seqaij matrix's row
    offsets, column indices and values (``handle``: a Mat handle, e.g. from aij_blocks).

    Values may be changed in place; leaving the block restores the array, which increases
    the matrix's object state, so preconditioners built on it see the change.  The views
    must not be used after the block.
    """

    def __init__(self, handle):
        self.handle = handle

    def __enter__(self):
        lib = _aij()
        self._n, self._ia, self._ja = lib["int"](), ctypes.c_void_p(), ctypes.c_void_p()
        done = ctypes.c_int()
        # shift 0, not symmetrised, not inode-compressed: PETSc returns its own arrays.
        check_error(lib["MatGetRowIJ"](self.handle, 0, 0, 0, ctypes.byref(self._n),
                                       ctypes.byref(self._ia), ctypes.byref(self._ja),
                                       ctypes.byref(done)), "MatGetRowIJ")
        if not done.value:
            raise RuntimeError("MatGetRowIJ is not supported for this matrix")
        self._a = ctypes.c_void_p()
        try:
            check_error(lib["MatSeqAIJGetArray"](self.handle, ctypes.byref(self._a)),
                        "MatSeqAIJGetArray")
        except RuntimeError:
            self._restore_ij()
            raise
        n = self._n.value
        ia = _int_view(self._ia.value, n + 1) if n else np.zeros(1, dtype=init().IntType)
        nnz = int(ia[n])
        ja = _int_view(self._ja.value, nnz)
        if nnz:
            a = np.ctypeslib.as_array(ctypes.cast(self._a.value,
                                                  ctypes.POINTER(ctypes.c_double)),
                                      shape=(nnz,))
        else:
            a = np.zeros(0)
        return ia, ja, a

    def _restore_ij(self):
        done = ctypes.c_int()
        check_error(_aij()["MatRestoreRowIJ"](self.handle, 0, 0, 0, ctypes.byref(self._n),
                                              ctypes.byref(self._ia), ctypes.byref(self._ja),
                                              ctypes.byref(done)), "MatRestoreRowIJ")

    def __exit__(self, *exc):
        err = _aij()["MatSeqAIJRestoreArray"](self.handle, ctypes.byref(self._a))
        self._restore_ij()
        check_error(err, "MatSeqAIJRestoreArray")
        return False


def snes_get_lag_preconditioner(snes):
    """SNESGetLagPreconditioner (petsc4py 3.18 wraps neither it nor the setter)."""
    if hasattr(snes, "getLagPreconditioner"):
        return int(snes.getLagPreconditioner())
    lag = int_ctype()(0)
    err = libpetsc().SNESGetLagPreconditioner(ctypes.c_void_p(snes.handle), ctypes.byref(lag))
    check_error(err, "SNESGetLagPreconditioner")
    return int(lag.value)


def snes_set_lag_preconditioner(snes, lag):
    """SNESSetLagPreconditioner: -2 rebuilds at the next Jacobian (then never), -1 never,
    k rebuilds every k-th Jacobian."""
    if hasattr(snes, "setLagPreconditioner"):
        snes.setLagPreconditioner(lag)
        return
    err = libpetsc().SNESSetLagPreconditioner(ctypes.c_void_p(snes.handle), int_ctype()(lag))
    check_error(err, f"SNESSetLagPreconditioner({lag})")


def snes_set_function_domain_error(snes):
    """SNESSetFunctionDomainError: the residual's argument lies outside the domain (an
    inverted element); the line search backtracks or the solve fails."""
    check_error(libpetsc().SNESSetFunctionDomainError(ctypes.c_void_p(snes.handle)),
                "SNESSetFunctionDomainError")


def snes_set_lag_jacobian(snes, lag, persists=False):
    """SNESSetLagJacobian and SNESSetLagJacobianPersists (petsc4py 3.18 wraps neither)."""
    handle = ctypes.c_void_p(snes.handle)
    check_error(libpetsc().SNESSetLagJacobian(handle, int_ctype()(lag)),
                "SNESSetLagJacobian")
    check_error(libpetsc().SNESSetLagJacobianPersists(handle, ctypes.c_int(1 if persists else 0)),
                "SNESSetLagJacobianPersists")


def snes_get_lag_jacobian(snes):
    """SNESGetLagJacobian."""
    lag = int_ctype()(0)
    check_error(libpetsc().SNESGetLagJacobian(ctypes.c_void_p(snes.handle), ctypes.byref(lag)),
                "SNESGetLagJacobian")
    return int(lag.value)
