"""The ring (annulus) test geometry: an all-hexahedral gmsh mesh, structured or not.

The annulus inner_radius <= r <= outer_radius lies in the xz plane and is extruded along
y from 0 to ``height``.  gmsh (on rank 0 only) meshes the annulus with quadrilaterals and
extrudes them in layers into hexahedra; the .msh file it writes is read back through
``read_mesh``, so every ring also exercises the importer.  Two layouts of the annulus:

- ``transfinite`` (the default): four transfinite quarter-annulus surfaces, so the
  quadrilaterals form a polar grid (nested under halving of ``size``);
- ``unstructured``: one surface meshed by gmsh's Frontal-Delaunay triangulation recombined
  by Blossom into quadrilaterals and smoothed (irregular vertex valences), each size an
  independent mesh: the "unstructured hexahedral meshes" of the paper's section 4.1.
  On a polar grid a P0 pressure can converge faster than its first order for a while (the
  cell centres of a regular grid are superconvergence points); an unstructured sequence
  shows the rates a general mesh gets.
"""

import math
import os
import tempfile

from plexem.mesh.core import MeshError
from plexem.mesh.importer import read_mesh
from plexem.petsc import init

PETSc = init()

RING_FACE_NAMES = ("inner", "outer", "bottom", "top")
RING_LAYOUTS = ("transfinite", "unstructured")
# Frontal-Delaunay triangles recombined by Blossom into quadrilaterals, 10 smoothing
# passes.  Measured (smallest scaled Jacobian at sizes 0.125, 0.0625, 0.03125): 0.76, 0.72,
# 0.71; gmsh's Frontal-Delaunay for quadrilaterals (Mesh.Algorithm 8) instead degrades with
# refinement (0.20, 0.11, 0.06), and simple recombination leaves triangles (wedges).
_UNSTRUCTURED_OPTIONS = (("Mesh.Algorithm", 6), ("Mesh.RecombinationAlgorithm", 1),
                         ("Mesh.Smoothing", 10))


def ring_divisions(size, height=0.25, inner_radius=0.25, outer_radius=0.5):
    """Cells (radial, around the whole circle, along y) of a ring with edge length ~size.

    The circumferential edge length is measured at the mean radius; each of the four
    quarters gets the same number of cells.
    """
    def cells(length):
        # The small tolerance keeps exact ratios (0.25 / 0.0625) from rounding up.
        return max(1, math.ceil(length / size - 1e-9))

    quarter = cells(0.25 * math.pi * (inner_radius + outer_radius))
    return cells(outer_radius - inner_radius), 4 * quarter, cells(height)


def create_ring(size=0.0625, comm=None, height=0.25, inner_radius=0.25, outer_radius=0.5,
                msh_path=None, layout="transfinite"):
    """The ring mesh named 'ring', distributed over ``comm``.

    Hexahedra of edge length about ``size`` (see ``ring_divisions``, which also gives the
    layers along y of the ``unstructured`` layout; halving ``size`` gives about 8 times
    more cells), laid out as ``layout`` says (module doc).  Face labels: ``inner``
    (r = inner_radius), ``outer`` (r = outer_radius), ``bottom`` (y = 0), ``top``
    (y = height); cell label ``ring``.
    The gmsh file is written to ``msh_path`` (kept) or to a temporary directory (removed).
    """
    comm = comm or PETSc.COMM_WORLD
    mpi = comm.tompi4py()
    if not (size > 0 and height > 0 and 0 < inner_radius < outer_radius):
        raise MeshError(f"ring: need size > 0, height > 0 and 0 < inner_radius < "
                        f"outer_radius; got size={size}, height={height}, "
                        f"inner_radius={inner_radius}, outer_radius={outer_radius}")
    if layout not in RING_LAYOUTS:
        raise MeshError(f"ring: layout must be one of {', '.join(RING_LAYOUTS)}; got "
                        f"'{layout}'")
    divisions = ring_divisions(size, height, inner_radius, outer_radius)
    tmpdir = None
    error = None
    if mpi.rank == 0:
        if msh_path is None:
            tmpdir = tempfile.TemporaryDirectory(prefix="plexem-ring-")
            msh_path = os.path.join(tmpdir.name, "ring.msh")
        try:
            _write_ring_msh(os.fspath(msh_path), divisions, height, inner_radius,
                            outer_radius, None if layout == "transfinite" else size)
        except Exception as exc:  # gmsh raises plain Exceptions; other ranks must not hang
            error = f"ring: gmsh failed to build the ring mesh: {type(exc).__name__}: {exc}"
    error = mpi.bcast(error, root=0)
    try:
        if error:
            raise MeshError(error)
        # Only rank 0 reads the file; the other ranks' path is not used.
        return read_mesh(msh_path if mpi.rank == 0 else "", comm=comm, name="ring")
    finally:
        if tmpdir is not None:
            tmpdir.cleanup()


def _write_ring_msh(path, divisions, height, r_in, r_out, unstructured_size=None):
    """Rank 0: mesh the ring with gmsh's built-in kernel and write it to ``path``
    (transfinite quarters, or with ``unstructured_size`` one unstructured annulus)."""
    import gmsh

    n_r, n_theta, n_y = divisions
    own_session = not gmsh.isInitialized()
    if own_session:
        # No config files (a user's gmshrc must not change the mesh); leave SIGINT alone.
        gmsh.initialize(readConfigFiles=False, interruptible=False)
    saved = {}  # gmsh options changed here, restored for a session that outlives the call
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("plexem_ring")
        geo = gmsh.model.geo
        centre = geo.addPoint(0, 0, 0)
        angles = [0.5 * math.pi * k for k in range(4)]
        # Points (r cos a, 0, r sin a): the angle increases from +x towards +z.
        lc = unstructured_size or 0.0  # 0: no point size (transfinite curves decide)
        inner = [geo.addPoint(r_in * math.cos(a), 0, r_in * math.sin(a), lc) for a in angles]
        outer = [geo.addPoint(r_out * math.cos(a), 0, r_out * math.sin(a), lc) for a in angles]
        inner_arcs = [geo.addCircleArc(inner[k], centre, inner[(k + 1) % 4])
                      for k in range(4)]
        outer_arcs = [geo.addCircleArc(outer[k], centre, outer[(k + 1) % 4])
                      for k in range(4)]
        surfaces = []
        if unstructured_size is None:
            radials = [geo.addLine(inner[k], outer[k]) for k in range(4)]
            for k in range(4):
                # Inner arc with increasing angle first: the loop turns clockwise in the
                # (x, z) plane, so the surface normal is +y, the extrusion direction, and
                # the extruded hexahedra have positive Jacobians in the VTK vertex order.
                loop = geo.addCurveLoop([inner_arcs[k], radials[(k + 1) % 4],
                                         -outer_arcs[k], -radials[k]])
                surfaces.append(geo.addPlaneSurface([loop]))
            for arc in inner_arcs + outer_arcs:
                geo.mesh.setTransfiniteCurve(arc, n_theta // 4 + 1)
            for line in radials:
                geo.mesh.setTransfiniteCurve(line, n_r + 1)
            for s in surfaces:
                geo.mesh.setTransfiniteSurface(s)
                geo.mesh.setRecombine(2, s)
        else:
            # The outer circle with decreasing angle (clockwise in (x, z): normal +y, as
            # above), the inner circle a hole.
            outer_loop = geo.addCurveLoop([-arc for arc in reversed(outer_arcs)])
            inner_loop = geo.addCurveLoop(inner_arcs)
            surfaces.append(geo.addPlaneSurface([outer_loop, inner_loop]))
            geo.mesh.setRecombine(2, surfaces[0])
            for name, value in _UNSTRUCTURED_OPTIONS + (("Mesh.MeshSizeMax",
                                                         unstructured_size),):
                saved[name] = gmsh.option.getNumber(name)
                gmsh.option.setNumber(name, value)
        extruded = geo.extrude([(2, s) for s in surfaces], 0, height, 0, numElements=[n_y],
                               recombine=True)
        geo.synchronize()
        volumes = [tag for dim, tag in extruded if dim == 3]
        groups = _classify_boundary(gmsh, volumes, height, r_in, r_out)
        for name in RING_FACE_NAMES:
            gmsh.model.addPhysicalGroup(2, groups[name], name=name)
        gmsh.model.addPhysicalGroup(3, volumes, name="ring")
        gmsh.model.mesh.generate(3)
        gmsh.option.setNumber("Mesh.MshFileVersion", 4.1)
        gmsh.write(path)
    finally:
        for name, value in saved.items():
            gmsh.option.setNumber(name, value)
        if own_session:
            gmsh.finalize()
        else:
            gmsh.model.remove()


def _classify_boundary(gmsh, volumes, height, r_in, r_out):
    """Boundary surfaces of the ring's volumes by name, from their bounding boxes."""
    tol = 1e-6 * max(r_out, height)
    groups = {name: [] for name in RING_FACE_NAMES}
    boundary = gmsh.model.getBoundary([(3, v) for v in volumes], combined=True,
                                      oriented=False)
    for _, tag in boundary:
        xmin, ymin, zmin, xmax, ymax, zmax = gmsh.model.getBoundingBox(2, tag)
        radius = max(abs(xmin), abs(xmax), abs(zmin), abs(zmax))
        if ymax < tol:
            groups["bottom"].append(tag)
        elif ymin > height - tol:
            groups["top"].append(tag)
        elif abs(radius - r_in) < tol:
            groups["inner"].append(tag)
        elif abs(radius - r_out) < tol:
            groups["outer"].append(tag)
        else:
            raise RuntimeError(f"boundary surface {tag} (bounding box {xmin}, {ymin}, "
                               f"{zmin}, {xmax}, {ymax}, {zmax}) is not a ring face")
    return groups
