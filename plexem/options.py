"""Reading plexem's own options from PETSc's options database, with validation.

Every experiment is an options file: values are read here with their defaults and checked
(the error names the option and what was expected).  ``unused_options`` asks PETSc which
options nobody read (PetscOptionsLeftGet, through ctypes), so a misspelt option is an error
instead of a silently ignored setting.
"""

import ctypes

from plexem.petsc import _check, init, int_ctype, libpetsc

PETSc = init()


class OptionError(ValueError):
    """A bad or unknown command-line / options-file setting."""


def _db():
    return PETSc.Options()


def _raw(name):
    db = _db()
    return db.getString(name) if db.hasName(name) else None


def get_string(name, default=None, choices=None):
    """-name as a string (default if absent); with ``choices``, one of them."""
    val = _raw(name)
    if val is None:
        val = default
    if choices is not None and val not in choices:
        raise OptionError(f"-{name}: '{val}' is not one of {', '.join(map(str, choices))}")
    return val


def get_real(name, default=None, positive=False, nonnegative=False):
    val = _raw(name)
    if val is None:
        return default
    try:
        out = float(val)
    except ValueError:
        raise OptionError(f"-{name}: expected a number, got '{val}'") from None
    if out != out:
        raise OptionError(f"-{name}: NaN is not allowed")
    if positive and not out > 0:
        raise OptionError(f"-{name}: must be positive, got {out}")
    if nonnegative and out < 0:
        raise OptionError(f"-{name}: must be non-negative, got {out}")
    return out


def get_int(name, default=None, minimum=None):
    val = _raw(name)
    if val is None:
        return default
    try:
        out = int(val)
    except ValueError:
        raise OptionError(f"-{name}: expected an integer, got '{val}'") from None
    if minimum is not None and out < minimum:
        raise OptionError(f"-{name}: must be at least {minimum}, got {out}")
    return out


def get_bool(name, default=False):
    val = _raw(name)
    if val is None:
        return default
    if val.lower() in ("", "1", "true", "yes", "on"):
        return True
    if val.lower() in ("0", "false", "no", "off"):
        return False
    raise OptionError(f"-{name}: expected true or false, got '{val}'")


def get_real_list(name, default=None, length=None):
    """-name a,b,c as a list of floats (``length`` entries if given)."""
    val = _raw(name)
    if val is None:
        return None if default is None else list(default)
    try:
        out = [float(v) for v in val.replace(" ", "").split(",") if v != ""]
    except ValueError:
        raise OptionError(f"-{name}: expected comma-separated numbers, got '{val}'") from None
    if length is not None and len(out) != length:
        raise OptionError(f"-{name}: expected {length} comma-separated numbers, got '{val}'")
    return out


def get_int_list(name, default=None, length=None, minimum=None):
    vals = get_real_list(name, default, length)
    if vals is None:
        return None
    if any(v != int(v) for v in vals):
        raise OptionError(f"-{name}: expected integers, got {vals}")
    out = [int(v) for v in vals]
    if minimum is not None and any(v < minimum for v in out):
        raise OptionError(f"-{name}: entries must be at least {minimum}, got {out}")
    return out


def set_default(name, value):
    """Put ``-name value`` in the database unless the user gave it (so files always win)."""
    db = _db()
    if not db.hasName(name):
        db.setValue(name, value)


def unused_options():
    """Names of the options set but never read (like -options_left), as a list."""
    lib = libpetsc()
    n = int_ctype()(0)
    names = ctypes.POINTER(ctypes.c_char_p)()
    values = ctypes.POINTER(ctypes.c_char_p)()
    err = lib.PetscOptionsLeftGet(None, ctypes.byref(n), ctypes.byref(names),
                                  ctypes.byref(values))
    _check(err, "PetscOptionsLeftGet")
    out = [names[i].decode() for i in range(n.value)]
    lib.PetscOptionsLeftRestore(None, ctypes.byref(n), ctypes.byref(names),
                                ctypes.byref(values))
    ignore = {"options_left", "options_file", "output_dir", "help", "log_view",
              "malloc_debug", "malloc_dump", "on_error_abort", "no_signal_handler",
              "start_in_debugger", "options_view", "options_monitor", "error_output_stdout"}
    return [o for o in out if o not in ignore and not o.startswith("log_view")]


def check_unused():
    """Raise OptionError if some option was set but no solver or experiment read it."""
    left = unused_options()
    if left:
        raise OptionError("unknown or unused option(s): " + ", ".join("-" + o for o in left)
                          + " (misspelt, wrong prefix, or not used by this experiment)")
