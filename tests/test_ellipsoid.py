"""The truncated-ellipsoid ventricle meshes (plexem.mesh.ellipsoid): dimensions of the
presets, labels, quality, cavity volume and bad input.  Counts are global, so the tests
hold on any number of ranks."""

import math

import numpy as np
import pytest
from helpers import petsc_options
from mpi4py import MPI

from plexem.mesh.build import create_box
from plexem.mesh.core import MeshError
from plexem.mesh.ellipsoid import (
    ELLIPSOID_LABELS,
    GENERATOR,
    PAPER_SIZES,
    EllipsoidShell,
    cavity_volume,
    create_ellipsoid,
    ellipsoid_arrays,
    preset,
    require_ventricle_labels,
)
from plexem.mesh.identity import coordinate_checksum
from plexem.mesh.options import mesh_from_options
from plexem.mesh.quality import cell_quality, quality_report
from plexem.options import OptionError
from plexem.petsc.plex import stratum

COMM = MPI.COMM_WORLD


@pytest.fixture(scope="module")
def paper():
    return create_ellipsoid(preset("paper"))


@pytest.fixture(scope="module")
def benchmark():
    return create_ellipsoid(preset("benchmark"))


def label_coordinates(mesh, name):
    """Coordinates of all vertices of the faces of label ``name``, gathered on every rank."""
    verts = mesh.label_vertices(name)
    return np.vstack(COMM.allgather(mesh.coordinates[verts].reshape(-1, 3)))


def axial_radial(mesh, x):
    """(coordinate along the long axis, distance from it) of points x."""
    k0 = mesh.shell.long_axis()
    axial = x @ k0
    return axial, np.linalg.norm(x - axial[:, None] * k0[None, :], axis=1)


def wall_dimensions(mesh, equator):
    """Measured height, outer diameter, apex wall and wall at the plane ``equator``."""
    endo_ax, endo_r = axial_radial(mesh, label_coordinates(mesh, "endo"))
    epi_ax, epi_r = axial_radial(mesh, label_coordinates(mesh, "epi"))
    h = mesh.shell.size
    band_endo = np.abs(endo_ax - equator) < h / 2
    band_epi = np.abs(epi_ax - equator) < h / 2
    return {"height": epi_ax.max() - epi_ax.min(), "diameter": 2 * epi_r.max(),
            "apex_wall": endo_ax.min() - epi_ax.min(),
            "equator_wall": epi_r[band_epi].max() - endo_r[band_endo].max()}


# -- dimensions ---------------------------------------------------------------------------
@pytest.mark.parallel
def test_paper_preset_dimensions(paper):
    # Section 4.5 of the paper: height 6.8, diameter 6.6, walls 0.5 (apex), 1.3 (equator).
    h = paper.shell.size
    dims = wall_dimensions(paper, equator=0.0)
    for key, want in (("height", 6.8), ("diameter", 6.6), ("apex_wall", 0.5),
                      ("equator_wall", 1.3)):
        assert abs(dims[key] - want) < h, (key, dims[key], want)
    lo, hi = paper.bounding_box()
    assert hi[1] == pytest.approx(0.0, abs=1e-12)  # base plane y = 0, long axis y
    assert lo[1] < -6.8 + h


@pytest.mark.parallel
def test_benchmark_preset_dimensions(benchmark):
    # Land et al. 2015: endo (7, 17), epi (10, 20) mm, base z = 5.
    h = benchmark.shell.size
    dims = wall_dimensions(benchmark, equator=0.0)
    assert abs(dims["height"] - 25.0) < h
    assert abs(dims["diameter"] - 20.0) < h
    assert abs(dims["apex_wall"] - 3.0) < h
    assert abs(dims["equator_wall"] - 3.0) < h
    lo, hi = benchmark.bounding_box()
    assert hi[2] == pytest.approx(5.0, abs=1e-12)


@pytest.mark.parallel
@pytest.mark.parametrize("which", ["paper", "benchmark"])
def test_boundary_vertices_lie_on_their_surfaces(which, request):
    mesh = request.getfixturevalue(which)
    shell = mesh.shell
    for name, (a, c) in (("endo", shell.endo), ("epi", shell.epi)):
        ax, r = axial_radial(mesh, label_coordinates(mesh, name))
        assert np.abs((r / a) ** 2 + (ax / c) ** 2 - 1).max() < 1e-12, name
    ax, _ = axial_radial(mesh, label_coordinates(mesh, "base"))
    assert np.abs(ax - shell.base).max() < 1e-12


def test_paper_coarse_preset_has_about_the_papers_cells(paper):
    # The paper's coarse mesh has 13,793 hexahedra.
    assert abs(paper.num_global_cells - 13793) / 13793 < 0.05
    assert paper.shell.size == PAPER_SIZES["coarse"]


# -- reproducibility ----------------------------------------------------------------------
# The checksum of the benchmark preset at size 3 mm (352 cells) as construction version
# "o-grid 2" builds it (plexem.mesh.identity).  A change of construction must bump the
# version in GENERATOR and this value; anything else changing it is a reproducibility bug.
SMALL_PRESET = dict(name="benchmark", size=3.0)
SMALL_PRESET_CHECKSUM = "fbeea2a22a2bc0465fd21cf6e840f85d23dec471e02b0844c309b43651d114f7"


def test_small_preset_checksum():
    assert GENERATOR == "plexem.mesh.ellipsoid o-grid 2"
    shell = preset(SMALL_PRESET["name"], size=SMALL_PRESET["size"])
    points, hexes, _ = ellipsoid_arrays(shell)
    assert (len(hexes), len(points)) == (352, 555)
    assert coordinate_checksum(points) == SMALL_PRESET_CHECKSUM


@pytest.mark.parallel
def test_identity_is_the_same_on_any_number_of_ranks(paper):
    from petsc4py import PETSc

    # The coarse paper ventricle distributed here, and built again on this rank alone.
    serial = create_ellipsoid(preset("paper"), comm=PETSc.COMM_SELF)
    ident = paper.identity()
    assert ident == serial.identity()
    assert ident["generator"] == GENERATOR
    assert (ident["cells"], ident["vertices"]) == (paper.num_global_cells,
                                                    paper.num_global_vertices)
    # The checksum ignores the order of the vertices, and sees a moved one.
    x = serial.coordinates
    assert coordinate_checksum(x[::-1]) == ident["checksum"]
    moved = x.copy()
    moved[0, 0] += 1e-8
    assert coordinate_checksum(moved) != ident["checksum"]


# -- labels -------------------------------------------------------------------------------
@pytest.mark.parallel
def test_labels_cover_the_boundary_once(benchmark):
    mesh = benchmark
    fstart, fend = mesh.dm.getHeightStratum(1)
    boundary = np.flatnonzero(mesh._boundary_face_mask()) + fstart
    counts = np.zeros(fend - fstart, dtype=int)
    for name in ELLIPSOID_LABELS:
        faces = stratum(mesh.dm, name)
        faces = faces[(faces >= fstart) & (faces < fend)]
        assert COMM.allreduce(len(faces)) > 0, name
        counts[faces - fstart] += 1
    assert (counts[boundary - fstart] == 1).all(), "boundary face in no label or in two"
    assert counts.sum() == len(boundary), "a label marks an interior face"
    require_ventricle_labels(mesh)


# -- quality ------------------------------------------------------------------------------
def test_quality_of_a_cube_and_a_sheared_cell():
    cube = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0],
                     [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], dtype=float)
    sj, ar = cell_quality(cube, np.arange(8)[None, :])
    assert sj[0] == pytest.approx(1.0, abs=1e-14)
    assert ar[0] == pytest.approx(1.0, abs=1e-14)
    sheared = cube.copy()
    sheared[4:, 0] += 1.0  # top face shifted by 1: the vertical edges lean at 45 degrees
    sj, ar = cell_quality(sheared, np.arange(8)[None, :])
    assert sj[0] == pytest.approx(1 / math.sqrt(2), abs=1e-14)
    assert ar[0] == pytest.approx(math.sqrt(2), abs=1e-14)


@pytest.mark.parallel
@pytest.mark.parametrize("which", ["paper", "benchmark"])
def test_presets_have_no_degenerate_cells(which, request):
    rep = quality_report(request.getfixturevalue(which))
    # The O-grid's worst corners are those of its central block, where three cells share
    # 360 degrees (about 120 each: scaled Jacobian sin 120 = 0.87 before the mapping to the
    # wall); 0.7 leaves room for the map, and no construction defect stays above it.
    assert 0.7 < rep["scaled_jacobian_min"] <= rep["scaled_jacobian_max"] <= 1 + 1e-12
    # Cells are about as long along the wall as they are wide, and the wall is divided
    # into layers of about h: no cell is a sliver.
    assert 1 <= rep["aspect_ratio_min"] <= rep["aspect_ratio_max"] < 3


# -- cavity volume ------------------------------------------------------------------------
def exact_cavity(shell):
    """Volume of the spheroid x^2/a^2 + y^2/a^2 + z^2/c^2 <= 1 below z = base."""
    a, c = shell.endo
    b = shell.base
    return math.pi * a * a * ((b + c) - (b**3 + c**3) / (3 * c * c))


@pytest.mark.parallel
def test_cavity_volume_converges_to_the_spheroids():
    errors = []
    for size in (2.0, 1.0):
        mesh = create_ellipsoid(preset("benchmark", size=size))
        errors.append(abs(cavity_volume(mesh) / exact_cavity(mesh.shell) - 1))
    # Faceting error O(h^2): halving h divides it by about 4.
    assert errors[1] < 0.01
    assert errors[0] / errors[1] > 3


@pytest.mark.parallel
def test_cavity_volume_of_displacements(benchmark):
    mesh = benchmark
    v0 = cavity_volume(mesh)
    x = mesh.coordinates
    # A rigid motion (rotation about the long axis and a translation) keeps the volume.
    angle = 0.3
    rot = np.array([[math.cos(angle), -math.sin(angle), 0], [math.sin(angle),
                                                             math.cos(angle), 0], [0, 0, 1]])
    u = x @ rot.T + np.array([1.0, -2.0, 0.5]) - x
    assert cavity_volume(mesh, u) == pytest.approx(v0, rel=1e-12)
    # Stretching by s along the axis (about the base plane) and by r across it: r^2 s V.
    r, s = 1.1, 0.9
    moved = x.copy()
    moved[:, :2] *= r
    moved[:, 2] = 5.0 + s * (x[:, 2] - 5.0)
    assert cavity_volume(mesh, moved - x) == pytest.approx(r * r * s * v0, rel=1e-12)


# -- options and bad input ----------------------------------------------------------------
@pytest.mark.parallel
def test_mesh_from_options_builds_the_benchmark():
    with petsc_options(mesh_type="ellipsoid", ellipsoid_preset="benchmark", mesh_size=2.0,
                       ellipsoid_layers=2):
        mesh = mesh_from_options()
    assert mesh.shell.endo == (7.0, 17.0) and mesh.shell.layers == 2
    assert mesh.shell.size == 2.0
    lo, hi = mesh.bounding_box()
    assert hi[2] == pytest.approx(5.0)


@pytest.mark.parallel
def test_explicit_parameters_override_the_preset():
    with petsc_options(mesh_type="ellipsoid", ellipsoid_preset="benchmark",
                       ellipsoid_endo="5,12", ellipsoid_epi="8,15", ellipsoid_base="2",
                       ellipsoid_axis="x", mesh_size=2.0):
        mesh = mesh_from_options()
    lo, hi = mesh.bounding_box()
    assert hi[0] == pytest.approx(2.0)
    assert lo[0] == pytest.approx(-15.0, abs=2.0)
    assert np.allclose(mesh.shell.long_axis(), [1, 0, 0])


@pytest.mark.parallel
def test_epicardium_must_enclose_the_endocardium():
    with pytest.raises(MeshError, match="does not enclose the endocardium"):
        create_ellipsoid(EllipsoidShell(endo=(7.0, 17.0), epi=(6.0, 20.0), base=5.0))


@pytest.mark.parallel
@pytest.mark.parametrize("base", [17.0, 25.0, -18.0])
def test_truncation_plane_must_cut_the_shell(base):
    with pytest.raises(MeshError, match="truncation plane"):
        create_ellipsoid(EllipsoidShell(endo=(7.0, 17.0), epi=(10.0, 20.0), base=base))


@pytest.mark.parallel
def test_a_mesh_without_the_labels_is_refused():
    box = create_box([2, 2, 2])
    with pytest.raises(MeshError, match="missing: endo, epi, base"):
        require_ventricle_labels(box)


@pytest.mark.parallel
def test_bad_ellipsoid_options():
    with petsc_options(mesh_type="ellipsoid", ellipsoid_preset="sphere"):
        with pytest.raises(OptionError, match="ellipsoid_preset"):
            mesh_from_options()
    with petsc_options(mesh_type="ellipsoid", ellipsoid_endo="7"):
        with pytest.raises(OptionError, match="ellipsoid_endo"):
            mesh_from_options()
    with petsc_options(mesh_type="ellipsoid", ellipsoid_axis="w"):
        with pytest.raises(OptionError, match="ellipsoid_axis"):
            mesh_from_options()
