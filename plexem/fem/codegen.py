"""Specialising code templates per kernel, with numba's on-disk cache intact.

numba cannot cache a function that receives another jitted function as an argument or
through a closure (it recompiles it in every process).  So the generic loops, and the
physics kernels that are generic over a law, are *templates*: ordinary, importable modules
(plexem/fem/templates/, plexem/physics/templates/) whose kernels and compile-time constants
come from one import of placeholders, e.g.

    from plexem.slots import jacobian_kernel, jacobian_kernel_reads

``specialise(template, bindings, entry_points)`` reads the template's source, replaces that
import, and only that, by the bound names, and loads the result as a module of its own:

- a numba dispatcher (a module-level @numba.njit function) is imported by module and name,
  ``from plexem.fem.standard import laplace_jacobian as jacobian_kernel``; a slot
  ``<name>_reads`` of the same import gets the dispatcher's ``kernel_reads`` tuple, which the
  loops use as compile-time constants to skip computing inputs a kernel never looks at;
- a module is imported under the slot's name (``import plexem.physics.incompressible as
  formulation``), and the template calls its functions as ``formulation.kinematics(...)``;
- a bool, int, float or str becomes a literal (``PROJECTED = False``), a compile-time
  constant for numba: the branches it disables cost nothing;
- slots left unbound stay imported from plexem.slots: compiling a function that uses one
  fails with a typing error naming it.

The replacement keeps the import's line count, so line numbers in tracebacks and numba
errors are those of the template file, which can be read, linted and stepped into.
``Template(module, **bindings)`` carries bindings of a variant of a template (e.g.
``PROJECTED``); those given to ``specialise`` are added to them.

The loaded module is written to ``generated/plexem_generated_<digest>.py`` in the cache
directory, the digest being that of its source, and numba caches its functions beside it.
The cache directory itself is keyed on all of plexem's sources (plexem.CACHE_DIR), so a
change to a template, a kernel or anything they call can never pick up a stale compiled
loop.  Templates import everything by absolute name (the copy is not in their package) and
use their slots only inside functions.
"""

import ast
import dis
import hashlib
import importlib.util
import inspect
import numbers
import os
import pathlib
import sys
import tempfile
import types

import plexem

SLOTS_MODULE = "plexem.slots"

_loaded = {}
_parsed = {}


class Template:
    """A template module with some of its slots bound (``bindings``: slot -> value)."""

    def __init__(self, module, **bindings):
        if isinstance(module, Template):
            bindings = {**module.bindings, **bindings}
            module = module.module
        if not isinstance(module, types.ModuleType):
            raise TypeError(f"a template is a module, got {module!r}")
        self.module = module
        self.bindings = bindings

    def bind(self, **bindings):
        """This template with more (or other) slots bound."""
        return Template(self, **bindings)

    def __repr__(self):
        args = "".join(f", {k}={v!r}" for k, v in sorted(self.bindings.items()))
        return f"Template({self.module.__name__}{args})"


def _generated_dir():
    base = plexem.CACHE_DIR or pathlib.Path(tempfile.gettempdir()) / "plexem-generated"
    path = pathlib.Path(base) / "generated"
    path.mkdir(parents=True, exist_ok=True)
    return path


def kernel_ref(kernel):
    """(module, name) of a module-level numba dispatcher, for import by generated code."""
    py = getattr(kernel, "py_func", None)
    if py is None:
        raise TypeError(f"{kernel!r} is not a numba-compiled function (use @numba.njit)")
    mod, name = py.__module__, py.__name__
    if getattr(sys.modules.get(mod), name, None) is not kernel:
        raise TypeError(f"kernel {mod}.{name} must be a module-level @numba.njit function so "
                        "compiled loops can import it")
    return mod, name


# Instructions that only write or delete a local: a parameter that appears in no other
# instruction is never read.
_WRITES = {"STORE_FAST", "DELETE_FAST"}


def kernel_reads(kernel):
    """Per parameter of a numba kernel, whether its body may read it (a tuple of bools).

    Found from the bytecode of the Python function: a parameter is unread if no instruction
    other than a store names it and no nested function captures it.  That is exact for the
    code numba compiles (nopython functions cannot reach their locals in any other way) and
    errs on the side of "read" for anything unusual (e.g. a parameter reassigned, then
    read).
    """
    code = kernel.py_func.__code__
    nparams = code.co_argcount + code.co_kwonlyargcount
    params = code.co_varnames[:nparams]
    if code.co_flags & (inspect.CO_VARARGS | inspect.CO_VARKEYWORDS):
        return (True,) * nparams
    named = set(code.co_cellvars) | set(code.co_freevars)
    for ins in dis.get_instructions(code):
        if ins.opname in _WRITES:
            continue
        val = ins.argval
        if isinstance(val, str):
            named.add(val)
        elif isinstance(val, tuple):
            named.update(v for v in val if isinstance(v, str))
    return tuple(p in named for p in params)


def _parse(module):
    """(source lines, first and last line of the slot import, slot names) of a template."""
    name = module.__name__
    if name not in _parsed:
        path = getattr(module, "__file__", None)
        if not path or not path.endswith(".py"):
            raise TypeError(f"template {name}: no Python source file")
        source = pathlib.Path(path).read_text()
        found = []
        for node in ast.parse(source, path).body:
            if isinstance(node, ast.ImportFrom) and node.module == SLOTS_MODULE:
                found.append(node)
            elif isinstance(node, ast.ImportFrom) and node.level:
                raise ValueError(f"template {name}, line {node.lineno}: relative import (the "
                                 "specialised copy is not in the template's package)")
        if len(found) != 1:
            raise ValueError(f"template {name}: {len(found)} imports from {SLOTS_MODULE} at "
                             "module level, one expected")
        node = found[0]
        if any(a.asname for a in node.names):
            raise ValueError(f"template {name}, line {node.lineno}: slots are imported under "
                             "their own names")
        _parsed[name] = (source.splitlines(), node.lineno, node.end_lineno,
                         tuple(a.name for a in node.names))
    return _parsed[name]


def _statement(slot, value):
    """The statement that binds ``slot`` to ``value`` in generated code."""
    if isinstance(value, types.ModuleType):
        return f"import {value.__name__} as {slot}"
    if hasattr(value, "py_func"):
        mod, name = kernel_ref(value)
        return f"from {mod} import {name}" + ("" if name == slot else f" as {slot}")
    if isinstance(value, (bool, str)):
        return f"{slot} = {value!r}"
    if isinstance(value, numbers.Integral):
        return f"{slot} = {int(value)!r}"
    if isinstance(value, numbers.Real) and float(value) == float(value) and \
            abs(float(value)) != float("inf"):
        return f"{slot} = {float(value)!r}"
    raise TypeError(f"slot {slot}: cannot bind {value!r} (a numba function, a module, or a "
                    "bool, int, finite float or str)")


def specialised_source(template, bindings=None):
    """The source of ``template`` (a module or a Template) with its slots bound."""
    template = Template(template, **(bindings or {}))
    lines, first, last, slots = _parse(template.module)
    bound = template.bindings
    unknown = sorted(set(bound) - set(slots))
    if unknown:
        raise ValueError(f"template {template.module.__name__} has no slot "
                         f"{', '.join(unknown)} (its slots: {', '.join(slots)})")
    statements = []
    unbound = []
    for slot in slots:
        kernel = bound.get(slot[:-len("_reads")]) if slot.endswith("_reads") else None
        if slot in bound:
            statements.append(_statement(slot, bound[slot]))
        elif hasattr(kernel, "py_func"):
            statements.append(f"{slot} = {kernel_reads(kernel)!r}")
        else:
            unbound.append(slot)
    if unbound:
        statements.append(f"from {SLOTS_MODULE} import {', '.join(unbound)}")
    # As many lines as the import had, so the template's line numbers stay valid.
    nlines = last - first + 1
    per_line = -(-len(statements) // nlines)
    block = ["; ".join(statements[i:i + per_line])
             for i in range(0, per_line * nlines, per_line)]
    summary = ", ".join(f"{k}={getattr(v, '__name__', v)!r}" for k, v in sorted(bound.items()))
    return "\n".join(lines[:first - 1] + block + lines[last:]) + (
        f"\n# generated by plexem.fem.codegen from {template.module.__name__} "
        f"({summary}): do not edit\n")


def specialise(template, bindings, entry_points):
    """Load ``template`` (a module, or a Template with some slots bound) with its slots bound
    to ``bindings`` (slot -> numba function, module or constant; module doc).

    Returns a tuple of the module's functions named in ``entry_points``.
    """
    source = specialised_source(template, bindings)
    digest = hashlib.sha1(source.encode()).hexdigest()[:16]
    modname = f"plexem_generated_{digest}"
    if modname not in _loaded:
        path = _generated_dir() / f"{modname}.py"
        if not path.exists() or path.read_text() != source:
            # Several ranks may race here: write privately, then rename atomically.
            tmp = path.with_suffix(f".{os.getpid()}.tmp")
            tmp.write_text(source)
            os.replace(tmp, path)
        spec = importlib.util.spec_from_file_location(modname, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[modname] = module  # numba's cache needs the module importable by name
        spec.loader.exec_module(module)
        _loaded[modname] = module
    module = _loaded[modname]
    return tuple(getattr(module, name) for name in entry_points)
