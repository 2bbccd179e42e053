"""The ring (annulus) test geometry: a structured all-hexahedral gmsh mesh.

The annulus inner_radius <= r <= outer_radius lies in the xz plane and is extruded along
y from 0 to ``height``.  gmsh (on rank 0 only) meshes four transfinite quarter-annulus
surfaces with quadrilaterals and extrudes them in layers into hexahedra; the .msh file it
writes is read back through ``read_mesh``, so every ring also exercises the importer.
"""

import math
import os
import tempfile

from plexem.mesh.core import MeshError
from plexem.mesh.importer import read_mesh
from plexem.petsc import init

PETSc = init()

RING_FACE_NAMES = ("inner", "outer", "bottom", "top")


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
                msh_path=None):
    """The ring mesh named 'ring', distributed over ``comm``.

    Hexahedra of edge length about ``size`` (see ``ring_divisions``; halving ``size``
    gives about 8 times more cells).  Face labels: ``inner`` (r = inner_radius), ``outer``
    (r = outer_radius), ``bottom`` (y = 0), ``top`` (y = height); cell label ``ring``.
    The gmsh file is written to ``msh_path`` (kept) or to a temporary directory (removed).
    """
    comm = comm or PETSc.COMM_WORLD
    mpi = comm.tompi4py()
    if not (size > 0 and height > 0 and 0 < inner_radius < outer_radius):
        raise MeshError(f"ring: need size > 0, height > 0 and 0 < inner_radius < "
                        f"outer_radius; got size={size}, height={height}, "
                        f"inner_radius={inner_radius}, outer_radius={outer_radius}")
    divisions = ring_divisions(size, height, inner_radius, outer_radius)
    tmpdir = None
    error = None
    if mpi.rank == 0:
        if msh_path is None:
            tmpdir = tempfile.TemporaryDirectory(prefix="plexem-ring-")
            msh_path = os.path.join(tmpdir.name, "ring.msh")
        try:
            _write_ring_msh(os.fspath(msh_path), divisions, height, inner_radius,
                            outer_radius)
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


def _write_ring_msh(path, divisions, height, r_in, r_out):
    """Rank 0: mesh the ring with gmsh's built-in kernel and write it to ``path``."""
    import gmsh

    n_r, n_theta, n_y = divisions
    own_session = not gmsh.isInitialized()
    if own_session:
        # No config files (a user's gmshrc must not change the mesh); leave SIGINT alone.
        gmsh.initialize(readConfigFiles=False, interruptible=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("plexem_ring")
        geo = gmsh.model.geo
        centre = geo.addPoint(0, 0, 0)
        angles = [0.5 * math.pi * k for k in range(4)]
        # Points (r cos a, 0, r sin a): the angle increases from +x towards +z.
        inner = [geo.addPoint(r_in * math.cos(a), 0, r_in * math.sin(a)) for a in angles]
        outer = [geo.addPoint(r_out * math.cos(a), 0, r_out * math.sin(a)) for a in angles]
        inner_arcs = [geo.addCircleArc(inner[k], centre, inner[(k + 1) % 4])
                      for k in range(4)]
        outer_arcs = [geo.addCircleArc(outer[k], centre, outer[(k + 1) % 4])
                      for k in range(4)]
        radials = [geo.addLine(inner[k], outer[k]) for k in range(4)]
        surfaces = []
        for k in range(4):
            # Inner arc with increasing angle first: the loop turns clockwise in the (x, z)
            # plane, so the surface normal is +y, the extrusion direction, and the
            # extruded hexahedra have positive Jacobians in the VTK vertex order.
            loop = geo.addCurveLoop([inner_arcs[k], radials[(k + 1) % 4], -outer_arcs[k],
                                     -radials[k]])
            surfaces.append(geo.addPlaneSurface([loop]))
        for arc in inner_arcs + outer_arcs:
            geo.mesh.setTransfiniteCurve(arc, n_theta // 4 + 1)
        for line in radials:
            geo.mesh.setTransfiniteCurve(line, n_r + 1)
        for s in surfaces:
            geo.mesh.setTransfiniteSurface(s)
            geo.mesh.setRecombine(2, s)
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
