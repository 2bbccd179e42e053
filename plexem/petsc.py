"""PETSc initialisation and the few low-level bindings plexem needs.

``init(argv)`` initialises petsc4py with the command line (so every ``-option`` reaches
the options database) exactly once.  ``mat_set_values_local`` is PETSc's
MatSetValuesLocal as a numba external function, so compiled assembly loops insert element
matrices without returning to Python.  The symbol is resolved by name when a compiled
function is loaded, which keeps numba's on-disk cache valid across processes.
"""

import sys

import numpy as np

_initialised = False


def init(argv=None):
    """Initialise petsc4py with ``argv`` (default: sys.argv); later calls are no-ops."""
    global _initialised
    if not _initialised:
        import petsc4py

        if "petsc4py.PETSc" not in sys.modules:
            petsc4py.init(sys.argv if argv is None else argv)
        _initialised = True
    from petsc4py import PETSc

    return PETSc


def _libpetsc_path():
    """Path of the libpetsc shared library that petsc4py loaded (read from the process map)."""
    init()
    try:
        with open("/proc/self/maps") as maps:
            for line in maps:
                name = line.split()[-1]
                if "libpetsc" in name and ".so" in name:
                    return name
    except OSError:
        pass
    import ctypes.util

    path = ctypes.util.find_library("petsc")
    if path is None:
        raise RuntimeError("cannot locate the libpetsc shared library petsc4py uses")
    return path


def _bind():
    PETSc = init()
    import llvmlite.binding as llb
    from numba import types

    llb.load_library_permanently(_libpetsc_path())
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
    """Register TSARKIMEX type "ars111": the IMEX Euler scheme of the paper (eq. (3.2)).

    Stage 1 is explicit (Y1 = U_n), stage 2 solves Y2 = U_n + h F_I(Y2) + h G(Y1) and
    U_{n+1} = Y2: backward Euler for the stiff part, forward Euler for the non-stiff part,
    one implicit solve per step.  (PETSc's 1BEE is different: a full backward Euler step for
    the error estimate plus two IMEX half steps, three implicit solves per step.)  Uses the
    public TSARKIMEXRegister through ctypes: petsc4py does not wrap it.
    """
    if "ars111" in _registered:
        return "ars111"
    import ctypes

    init()
    lib = ctypes.CDLL(_libpetsc_path())
    dbl = ctypes.POINTER(ctypes.c_double)
    arrays = [np.ascontiguousarray(a, dtype=np.float64) for a in (
        [[0.0, 0.0], [0.0, 1.0]],   # At: implicit tableau
        [0.0, 1.0],                 # bt
        [[0.0, 0.0], [1.0, 0.0]],   # A: explicit tableau
        [1.0, 0.0])]                # b: U_{n+1} = Y2 (stiffly accurate)
    ptr = [a.ctypes.data_as(dbl) for a in arrays]
    pint = ctypes.c_int64 if np.dtype(init().IntType).itemsize == 8 else ctypes.c_int32
    err = lib.TSARKIMEXRegister(b"ars111", pint(1), pint(2), ptr[0], ptr[1], None, ptr[2],
                                ptr[3], None, None, None, pint(0), None, None)
    if err:
        raise RuntimeError(f"TSARKIMEXRegister failed with PETSc error {err}")
    _registered.add("ars111")
    return "ars111"
