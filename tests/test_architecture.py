"""The layers of plexem (docs/architecture.md), read from every module's imports (ast, no
import): a module imports only its own layer and those below it, never a private
(``_``-prefixed) module or name of another package, and an experiment never imports another
experiment."""

import ast
import pathlib

import pytest
from helpers import ROOT

PACKAGE = pathlib.Path(ROOT) / "plexem"

# Lowest first; a module may import its own layer and the layers before it.  A package is
# plexem's root module or one of its top-level modules or subpackages, with everything in it.
LAYERS = [
    ("plexem",),
    ("plexem.petsc", "plexem.views", "plexem.slots"),
    ("plexem.options",),
    ("plexem.physics",),
    ("plexem.fem",),
    ("plexem.mesh",),
    ("plexem.solvers",),
    ("plexem.io",),
    ("plexem.experiments",),
    ("plexem.cli", "plexem.__main__"),
]
RANK = {package: rank for rank, packages in enumerate(LAYERS) for package in packages}


def module_name(path):
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def package_of(module):
    """The package a module belongs to: plexem, or plexem.<first component>."""
    return ".".join(module.split(".")[:2])


def is_private(name):
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def is_module(dotted):
    """Whether plexem module ``dotted`` exists as a file or package under plexem/."""
    rel = pathlib.Path(*dotted.split(".")[1:]) if "." in dotted else pathlib.Path()
    base = PACKAGE / rel
    return base.with_suffix(".py").is_file() or (base / "__init__.py").is_file()


def is_package(module):
    return (PACKAGE / pathlib.Path(*module.split(".")[1:]) / "__init__.py").is_file()


def imports(module, source):
    """The syntax tree of ``source`` (module ``module``) and its plexem imports at any
    depth (functions too): (line, imported module, imported names or None, {local name:
    plexem module it is bound to})."""
    tree = ast.parse(source)
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name == "plexem" or alias.name.startswith("plexem."):
                    bound = ({alias.asname: alias.name} if alias.asname
                             else {"plexem": "plexem"})
                    out.append((node.lineno, alias.name, None, bound))
        elif isinstance(node, ast.ImportFrom):
            target = node.module or ""
            if node.level:
                base = module.split(".") if is_package(module) else module.split(".")[:-1]
                base = base[:len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            if target == "plexem" or target.startswith("plexem."):
                names = [alias.name for alias in node.names]
                bound = {alias.asname or alias.name: f"{target}.{alias.name}"
                         for alias in node.names if is_module(f"{target}.{alias.name}")}
                out.append((node.lineno, target, names, bound))
    return tree, out


def dotted(node):
    """``a.b.c`` of a chain of attributes on a name, else None."""
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        head = dotted(node.value)
        return head and f"{head}.{node.attr}"
    return None


def experiment_modules():
    """The modules registered in plexem.experiments.EXPERIMENTS (read from the source)."""
    tree = ast.parse((PACKAGE / "experiments" / "__init__.py").read_text())
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(
                isinstance(t, ast.Name) and t.id == "EXPERIMENTS" for t in node.targets):
            return {v.value for v in node.value.values}
    raise AssertionError("plexem/experiments/__init__.py defines no EXPERIMENTS")


def violations(module, source, experiments=frozenset()):
    """What is wrong with the imports of ``module`` (its ``source``), as messages."""
    own = package_of(module)
    tree, found = imports(module, source)
    out = []
    modules = {}  # local name -> the plexem module bound to it
    for line, target, names, bound in found:
        where = f"{module}:{line}"
        modules.update(bound)
        theirs = package_of(target)
        if theirs not in RANK:
            out.append(f"{where}: {target} is in no layer")
            continue
        if RANK[theirs] > RANK[own]:
            out.append(f"{where}: imports {target}, a layer above {own}")
        if theirs != own:
            private = [p for p in target.split(".") if is_private(p)]
            private += [n for n in names or () if is_private(n)]
            if private:
                out.append(f"{where}: reaches {', '.join(private)}, private to {theirs}")
        if module in experiments:
            other = [m for m in [target] + [f"{target}.{n}" for n in names or ()]
                     if m in experiments and m != module]
            if other:
                out.append(f"{where}: the experiment imports the experiment {other[0]}")
    # Private names reached through an imported module: loops._search, plexem.mesh._bulk.
    for node in ast.walk(tree):
        if not (isinstance(node, ast.Attribute) and is_private(node.attr)):
            continue
        chain = dotted(node.value)
        head = chain and chain.split(".")[0]
        if head not in modules:
            continue
        target = modules[head] + chain[len(head):]
        if is_module(target) and package_of(target) != own:
            out.append(f"{module}:{node.lineno}: reaches {target}.{node.attr}, private to "
                       f"{package_of(target)}")
    return out


MODULES = sorted(PACKAGE.rglob("*.py"))


def test_every_package_has_a_layer():
    missing = sorted({package_of(module_name(p)) for p in MODULES} - set(RANK))
    assert not missing, f"place these packages in LAYERS and docs/architecture.md: {missing}"


def test_imports_follow_the_layers():
    experiments = experiment_modules()
    problems = []
    for path in MODULES:
        problems += violations(module_name(path), path.read_text(), experiments)
    assert not problems, "\n".join(problems)


def test_the_document_lists_the_layers_in_order():
    doc = (pathlib.Path(ROOT) / "docs" / "architecture.md").read_text()
    rows = [line for line in doc.splitlines() if line.startswith("| ") and "`plexem" in line]
    listed = [tuple(sorted(p.strip().strip("`") for p in row.split("|")[2].split(",")))
              for row in rows]
    assert listed == [tuple(sorted(layer)) for layer in LAYERS]


@pytest.mark.parametrize("module, source, expected", [
    ("plexem.fem.space", "from plexem.mesh.core import Mesh", "a layer above"),
    ("plexem.mesh.core", "def f():\n    from plexem.solvers import ep", "a layer above"),
    ("plexem.solvers.ep", "from plexem.mesh import _bulk", "private to plexem.mesh"),
    ("plexem.options", "from plexem.petsc import _check", "private to plexem.petsc"),
    ("plexem.solvers.fibres", "import plexem.mesh._interpolate as m",
     "private to plexem.mesh"),
    ("plexem.solvers.ep", "from plexem.fem import loops\nloops._search(1, 2, 3, 4)",
     "plexem.fem.loops._search"),
    ("plexem.solvers.ep", "import plexem.fem.loops\nplexem.fem.loops._search(1, 2, 3, 4)",
     "plexem.fem.loops._search"),
    ("plexem.fem.codegen", "import plexem\nplexem._configure_numba_cache()",
     "private to plexem"),
    ("plexem.experiments.mms_ring", "from plexem.experiments.poisson import rate",
     "imports the experiment"),
    ("plexem.experiments.mms_ring", "from plexem.experiments import poisson",
     "imports the experiment"),
    ("plexem.physics.karma", "from plexem.newpackage import x", "in no layer"),
])
def test_the_checker_finds_what_it_forbids(module, source, expected):
    experiments = {"plexem.experiments.mms_ring", "plexem.experiments.poisson"}
    found = violations(module, source, experiments)
    assert any(expected in v for v in found), found


@pytest.mark.parametrize("module, source", [
    ("plexem.fem.loops", "from plexem.fem.templates import _helper"),  # inside fem
    ("plexem.mesh.build", "from plexem.mesh import _interpolate"),
    ("plexem.experiments.mms_ring", "from plexem.experiments.common import rate"),
    ("plexem.solvers.ep", "from plexem.petsc import __version__"),
    ("plexem.fem.assembly", "from plexem.fem import loops\nloops._search(1, 2, 3, 4)"),
    ("plexem.fem.codegen", "import plexem\nplexem.CACHE_DIR"),
    ("plexem.mesh.core", "from plexem.petsc.plex import stratum\nfrom plexem.fem import x"),
])
def test_the_checker_allows_what_the_layers_allow(module, source):
    experiments = {"plexem.experiments.mms_ring", "plexem.experiments.poisson"}
    assert violations(module, source, experiments) == []
