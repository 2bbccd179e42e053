"""Bad input gets one clear message (naming the option, file or label) and no traceback."""

import meshio
import numpy as np
import pytest
from helpers import run_plexem

from plexem.fem.space import DirichletBC, Field, FunctionSpace
from plexem.mesh.build import create_box
from plexem.mesh.core import MeshError


def _fails(args, *needles, code=2):
    r = run_plexem(args)
    assert r.returncode == code, (r.returncode, r.stdout, r.stderr)
    assert "Traceback" not in r.stderr, r.stderr
    for n in needles:
        assert n in r.stderr, r.stderr
    return r


BASE = ["-options_file", "run/poisson_mms.opts", "-poisson_refinements", "2"]


def test_missing_mesh_file(tmp_path):
    missing = str(tmp_path / "nowhere.msh")
    _fails([*BASE, "-mesh_type", "file", "-mesh_file", missing, "-mesh_box_faces", "2,2,2"],
           missing)


def test_non_hexahedral_mesh(tmp_path):
    path = str(tmp_path / "tets.msh")
    pts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=float)
    meshio.write(path, meshio.Mesh(pts, [("tetra", np.array([[0, 1, 2, 3]]))]),
                 file_format="gmsh22")
    _fails([*BASE, "-mesh_type", "file", "-mesh_file", path, "-mesh_box_faces", "2,2,2"],
           "hexahedra", "tetra")


def test_inverted_cell(tmp_path):
    path = str(tmp_path / "inverted.msh")
    pts = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0],
                    [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], dtype=float)
    cell = np.array([[4, 5, 6, 7, 0, 1, 2, 3]])  # top and bottom swapped: det J < 0
    meshio.write(path, meshio.Mesh(pts, [("hexahedron", cell)]), file_format="gmsh22")
    _fails([*BASE, "-mesh_type", "file", "-mesh_file", path, "-mesh_box_faces", "2,2,2"],
           "non-positive Jacobian", "cell 0")


def test_absent_label():
    _fails([*BASE, "-poisson_dirichlet", "xmin,nolabel"], "'nolabel'", "xmin")


@pytest.mark.parallel
def test_absent_label_in_space():
    mesh = create_box((2, 2, 2))
    with pytest.raises(MeshError, match="boundary label 'endo' is not in the mesh"):
        FunctionSpace(mesh, [Field("u", "Q1", 1)], bcs=[DirichletBC("u", "endo")])


def test_unknown_option():
    _fails([*BASE, "-poisson_ksp_typo", "cg"], "-poisson_ksp_typo")


def test_unknown_experiment():
    _fails(["-experiment", "nonsense"], "nonsense", "poisson_mms")


@pytest.mark.parametrize("opt,val,needle", [
    ("-mesh_box_faces", "0,2,2", "at least 1"),
    ("-mesh_box_faces", "2,2", "3 comma-separated"),
    ("-mesh_type", "sphere", "box, ring, file"),
    ("-poisson_refinements", "x", "integer"),
])
def test_bad_option_values(opt, val, needle):
    _fails([*BASE, opt, val], opt, needle)
