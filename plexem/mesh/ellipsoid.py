"""Truncated prolate ellipsoidal shells (idealised left ventricles): all-hexahedral gmsh
meshes with the boundary labels ``endo``, ``epi`` and ``base``, and the cavity volume.

Geometry.  In a local frame whose z axis is the long axis, the endocardium and epicardium
are the prolate spheroids x^2/a^2 + y^2/a^2 + z^2/c^2 = 1 with semi-axes (a, c) =
(short, long), centred at the origin, cut by the plane z = ``base`` (the basal cut); the
apex is at negative z.  ``axis`` turns the local frame by a cyclic permutation of the
coordinates (a rotation) so that the long axis is x, y or z of the mesh.

Construction (structured through the wall, unstructured along it).
1. Both surfaces are parametrised by s in [0, 1] from the apex to the base and the angle v
   around the axis: E(s, v) = (a sin(s U) cos v, a sin(s U) sin v, -c cos(s U)) with
   U = arccos(-base / c), so s = 1 is the basal cut on both surfaces.  A wall point is
   X(s, v, t) = (1 - t) E_endo(s, v) + t E_epi(s, v), t in [0, 1] from endo to epi.
2. (s, v) are polar coordinates (rho(s), v) of the unit disk, with rho(s) chosen so that
   the map from the disk to the mid-wall surface X(s, v, 1/2) is conformal: a cell that is
   square in the disk is square on the wall, and the apex (the disk's centre) is a regular
   point of the map (no degenerate cells).  gmsh (rank 0 only) meshes the disk with
   quadrilaterals (frontal-Delaunay for quads, blossom full-quad recombination) with the
   local size h / lambda(rho), lambda being the conformal scale factor, so the wall gets
   quadrilaterals of edge about h everywhere.
3. The quadrilaterals are mapped to the surfaces X(., ., t_k) of ``layers`` + 1 equally
   spaced values of t and joined into hexahedra (the number of layers is the largest wall
   thickness over h, rounded up, unless given).  Faces at t = 0 are ``endo``, at t = 1
   ``epi``, and those over the disk's boundary ``base``; the cells form ``myocardium``.
4. gmsh writes the hexahedra and labelled quadrilaterals to a .msh file, which is read
   back through plexem.mesh.importer.read_mesh and distributed like any mesh file.

Presets (``PRESETS``): the paper's ventricle (Ruiz-Baier et al. 2020, section 4.5): long
axis y, base-to-apex height 6.8 cm, outer equatorial diameter 6.6 cm, wall 0.5 cm at the
apex and 1.3 cm at the equator; the paper does not give the truncation height, we cut at
the equator (base plane y = 0, apex at y = -6.8), so epi = (3.3, 6.8), endo = (2.0, 6.3).
The community benchmark ellipsoid (Land et al. 2015): long axis z, mm, endo (7, 17),
epi (10, 20), base z = 5.
"""

import dataclasses
import math
import os
import tempfile

import numpy as np

from plexem.fem.reference import HEX_FACES
from plexem.mesh.core import MeshError, stratum
from plexem.mesh.importer import read_mesh
from plexem.petsc import init

PETSc = init()

ELLIPSOID_LABELS = ("endo", "epi", "base")
AXES = ("x", "y", "z")


@dataclasses.dataclass(frozen=True)
class EllipsoidShell:
    """A truncated prolate ellipsoidal shell (see the module docstring).

    ``endo``, ``epi``: (short, long) semi-axes; ``base``: the truncation plane's coordinate
    along the long axis (the ellipsoids' centre is the origin); ``axis``: 'x', 'y' or 'z';
    ``size``: target edge length h; ``layers``: cells through the wall (None: from h).
    """

    endo: tuple
    epi: tuple
    base: float
    axis: str = "z"
    size: float = 1.0
    layers: int | None = None

    def validate(self):
        """Raise MeshError unless the epicardium encloses the endocardium and the plane
        cuts the cavity open."""
        a1, c1 = self.endo
        a2, c2 = self.epi
        if self.axis not in AXES:
            raise MeshError(f"ellipsoid: long axis must be one of x, y, z; got '{self.axis}'")
        if not min(a1, c1, a2, c2) > 0:
            raise MeshError(f"ellipsoid: semi-axes must be positive; got endo {self.endo}, "
                            f"epi {self.epi}")
        if not (a2 > a1 and c2 > c1):
            raise MeshError(f"ellipsoid: the epicardium (short, long) = ({a2:g}, {c2:g}) "
                            f"does not enclose the endocardium ({a1:g}, {c1:g}); both "
                            "epicardial semi-axes must exceed the endocardial ones")
        if not -c1 < self.base < c1:
            raise MeshError(f"ellipsoid: the truncation plane {self.axis} = {self.base:g} "
                            f"lies outside the shell's cavity: it must cut the endocardium, "
                            f"i.e. lie strictly between {-c1:g} and {c1:g} along the long "
                            "axis")
        if not self.size > 0:
            raise MeshError(f"ellipsoid: size must be positive, got {self.size}")
        if self.layers is not None and self.layers < 1:
            raise MeshError(f"ellipsoid: layers must be at least 1, got {self.layers}")

    # -- geometry in the local frame (long axis z) -----------------------------------------
    def opening_angles(self):
        """U_endo, U_epi: the parameter of the basal cut on each surface."""
        return (math.acos(-self.base / self.endo[1]), math.acos(-self.base / self.epi[1]))

    def wall_points(self, s, v, t):
        """Local-frame points X(s, v, t) (arrays broadcast together), shape (..., 3)."""
        u1, u2 = self.opening_angles()
        s, v, t = np.broadcast_arrays(np.asarray(s, float), np.asarray(v, float),
                                      np.asarray(t, float))
        out = np.zeros(s.shape + (3,))
        for (a, c), u, w in ((self.endo, u1, 1 - t), (self.epi, u2, t)):
            out[..., 0] += w * a * np.sin(s * u) * np.cos(v)
            out[..., 1] += w * a * np.sin(s * u) * np.sin(v)
            out[..., 2] += w * -c * np.cos(s * u)
        return out

    def wall_thickness(self, s):
        """|X(s, v, 1) - X(s, v, 0)| (independent of v)."""
        return np.linalg.norm(self.wall_points(s, 0.0, 1.0) - self.wall_points(s, 0.0, 0.0),
                              axis=-1)

    def num_layers(self):
        if self.layers is not None:
            return int(self.layers)
        thick = float(self.wall_thickness(np.linspace(0, 1, 201)).max())
        return max(1, math.ceil(thick / self.size - 1e-9))

    def rotation(self):
        """3x3 rotation taking local coordinates to mesh coordinates (long axis -> axis)."""
        k = AXES.index(self.axis)
        # Cyclic permutation: local z -> axis k, local x -> k + 1, local y -> k + 2.
        rot = np.zeros((3, 3))
        rot[(k + 1) % 3, 0] = rot[(k + 2) % 3, 1] = rot[k, 2] = 1.0
        return rot

    def long_axis(self):
        """Unit vector of the centreline from apex to base, in mesh coordinates (k0)."""
        return self.rotation()[:, 2].copy()

    def apex_base(self):
        """Long-axis coordinates of the epicardial apex and of the base plane."""
        return -self.epi[1], self.base


def _conformal_radius(shell, n=4001):
    """Tables (s, rho(s), lambda(s)) of the conformal map from the unit disk to the
    mid-wall surface: d ln rho / ds = |dM/ds| / r(s), rho(1) = 1, and lambda = r / rho is
    the length on the surface per unit length in the disk (the same in every direction)."""
    (a1, c1), (a2, c2) = shell.endo, shell.epi
    u1, u2 = shell.opening_angles()
    s = np.linspace(0.0, 1.0, n)
    ss = np.maximum(s, 1e-7)
    r = 0.5 * (a1 * np.sin(ss * u1) + a2 * np.sin(ss * u2))
    dr = 0.5 * (a1 * u1 * np.cos(ss * u1) + a2 * u2 * np.cos(ss * u2))
    dz = 0.5 * (c1 * u1 * np.sin(ss * u1) + c2 * u2 * np.sin(ss * u2))
    speed = np.hypot(dr, dz)
    # ln rho = ln s - int_s^1 (speed / r - 1 / s') ds'; the integrand is regular at 0.
    q = speed / r - 1.0 / ss
    q[0] = q[1]
    cum = np.concatenate([[0.0], np.cumsum(0.5 * (q[1:] + q[:-1]) * np.diff(s))])
    tail = cum[-1] - cum
    rho = s * np.exp(-tail)
    lam = np.empty(n)
    lam[1:] = r[1:] / rho[1:]
    lam[0] = dr[0] * np.exp(tail[0])  # lim r / rho = r'(0) / rho'(0)
    return s, rho, lam


def ellipsoid_arrays(shell):
    """Rank 0: (points, hexes, faces) of the shell in mesh coordinates; hexes in VTK order,
    faces = {label: quads}.  Calls gmsh for the quadrilaterals of the disk."""
    shell.validate()
    s_tab, rho_tab, lam_tab = _conformal_radius(shell)
    disk_xy, quads = _disk_quads(shell.size, rho_tab, lam_tab)
    rho = np.hypot(disk_xy[:, 0], disk_xy[:, 1])
    on_rim = rho > 1 - 1e-9
    s = np.interp(np.minimum(rho, 1.0), rho_tab, s_tab)
    s[on_rim] = 1.0  # the basal cut exactly
    v = np.arctan2(disk_xy[:, 1], disk_xy[:, 0])
    nl = shell.num_layers()
    t = np.linspace(0.0, 1.0, nl + 1)
    npts = len(disk_xy)
    local = shell.wall_points(s[None, :], v[None, :], t[:, None]).reshape(-1, 3)
    if shell.base == 0.0:
        local[np.tile(on_rim, nl + 1), 2] = 0.0
    points = local @ shell.rotation().T
    # Hexahedra: the disk quad on layer k, then on layer k + 1 (VTK order).
    layer = np.arange(nl)[:, None, None] * npts
    hexes = np.concatenate([quads[None] + layer, quads[None] + layer + npts], axis=2)
    hexes = hexes.reshape(-1, 8)
    hexes = _orient(points, hexes)
    faces = {"endo": hexes[:len(quads), :4], "epi": hexes[-len(quads):, 4:]}
    # Base: the disk's boundary edges (edges of one quad only), extruded through the wall.
    edges = np.concatenate([quads[:, [0, 1]], quads[:, [1, 2]], quads[:, [2, 3]],
                            quads[:, [3, 0]]])
    key = np.sort(edges, axis=1)
    _, inv, cnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    rim = edges[cnt[inv.ravel()] == 1]
    faces["base"] = np.concatenate([np.column_stack([rim[:, 0] + k * npts, rim[:, 1] + k * npts,
                                                     rim[:, 1] + (k + 1) * npts,
                                                     rim[:, 0] + (k + 1) * npts])
                                    for k in range(nl)])
    return points, hexes, faces


def _orient(points, hexes):
    """Hexahedra with a negative Jacobian at the centre turned over (bottom and top quads
    reversed), so that every cell is positively oriented in the VTK order."""
    x = points[hexes]
    e1 = (x[:, [1, 2, 6, 5]] - x[:, [0, 3, 7, 4]]).sum(axis=1)
    e2 = (x[:, [3, 2, 6, 7]] - x[:, [0, 1, 5, 4]]).sum(axis=1)
    e3 = (x[:, 4:] - x[:, :4]).sum(axis=1)
    det = np.einsum("ij,ij->i", np.cross(e1, e2), e3)
    flip = det < 0
    hexes = hexes.copy()
    hexes[flip] = hexes[flip][:, [0, 3, 2, 1, 4, 7, 6, 5]]
    return hexes


def _disk_quads(size, rho_tab, lam_tab):
    """Quadrilaterals of the unit disk with local size size / lambda(rho): (points (n x 2),
    quads (m x 4), counter-clockwise).

    gmsh meshes the disk of radius 1 - w (w: one cell at the rim) unstructured; its
    boundary nodes are then joined radially to their projections on the unit circle, so
    each quadrilateral at the rim has one edge on it (an unstructured quad with two rim
    edges would map to a cell with a straight angle, which is degenerate).
    """
    import gmsh

    rim_width = size / float(lam_tab[-1])
    inner = 1.0 - rim_width
    if inner < 0.5:
        raise MeshError(f"ellipsoid: size {size:g} is too large for this shell (the rim "
                        "layer would take half of the surface)")
    own = not gmsh.isInitialized()
    if own:
        gmsh.initialize(readConfigFiles=False, interruptible=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("plexem_ellipsoid_disk")
        disk = gmsh.model.occ.addDisk(0, 0, 0, inner, inner)
        gmsh.model.occ.synchronize()

        def local_size(dim, tag, x, y, z, lc):
            return float(size / np.interp(math.hypot(x, y), rho_tab, lam_tab))

        gmsh.model.mesh.setSizeCallback(local_size)
        for name, value in (("Mesh.MeshSizeExtendFromBoundary", 0),
                            ("Mesh.MeshSizeFromPoints", 0), ("Mesh.MeshSizeFromCurvature", 0),
                            ("Mesh.Algorithm", 8), ("Mesh.RecombinationAlgorithm", 3),
                            ("Mesh.RecombineAll", 1), ("Mesh.Smoothing", 5)):
            gmsh.option.setNumber(name, value)
        gmsh.model.mesh.generate(2)
        tags, coords, _ = gmsh.model.mesh.getNodes(2, disk, includeBoundary=True)
        etypes, _, enodes = gmsh.model.mesh.getElements(2, disk)
    finally:
        if own:
            gmsh.finalize()
        else:
            gmsh.model.remove()
    if list(etypes) != [3]:
        raise MeshError(f"ellipsoid: gmsh did not mesh the disk with quadrilaterals only "
                        f"(element types {list(etypes)})")
    index = np.full(int(tags.max()) + 1, -1, dtype=np.int64)
    index[tags.astype(np.int64)] = np.arange(len(tags))
    xy = coords.reshape(-1, 3)[:, :2]
    quads = index[np.asarray(enodes[0], dtype=np.int64).reshape(-1, 4)]
    # Unused nodes (none expected) would become isolated vertices: keep the used ones.
    used = np.unique(quads)
    renumber = np.full(len(xy), -1, dtype=np.int64)
    renumber[used] = np.arange(len(used))
    xy, quads = xy[used], renumber[quads]
    p = xy[quads]
    area = 0.5 * sum(p[:, k, 0] * p[:, (k + 1) % 4, 1] - p[:, (k + 1) % 4, 0] * p[:, k, 1]
                     for k in range(4))
    quads[area < 0] = quads[area < 0][:, ::-1]
    # The rim layer: boundary nodes of the inner disk in angular order, and their images.
    radius = np.hypot(xy[:, 0], xy[:, 1])
    ring = np.flatnonzero(radius > inner * (1 - 1e-9))
    ring = ring[np.argsort(np.arctan2(xy[ring, 1], xy[ring, 0]))]
    outer = len(xy) + np.arange(len(ring))
    xy = np.vstack([xy, xy[ring] / radius[ring, None]])
    nxt = np.roll(np.arange(len(ring)), -1)
    rim_quads = np.column_stack([ring, outer, outer[nxt], ring[nxt]])
    p = xy[rim_quads]
    area = 0.5 * sum(p[:, k, 0] * p[:, (k + 1) % 4, 1] - p[:, (k + 1) % 4, 0] * p[:, k, 1]
                     for k in range(4))
    rim_quads[area < 0] = rim_quads[area < 0][:, ::-1]
    return xy, np.vstack([quads, rim_quads])


def write_ellipsoid_msh(shell, path):
    """Rank 0: mesh ``shell`` and write it with gmsh to ``path`` (gmsh 4.1 format) with
    physical groups endo, epi, base (quadrilaterals) and myocardium (hexahedra)."""
    import gmsh

    points, hexes, faces = ellipsoid_arrays(shell)
    own = not gmsh.isInitialized()
    if own:
        gmsh.initialize(readConfigFiles=False, interruptible=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("plexem_ellipsoid")
        vol = gmsh.model.addDiscreteEntity(3)
        gmsh.model.mesh.addNodes(3, vol, np.arange(1, len(points) + 1), points.ravel())
        gmsh.model.mesh.addElementsByType(vol, 5, [], (hexes + 1).ravel())  # 8-node hex
        for name in ELLIPSOID_LABELS:
            surf = gmsh.model.addDiscreteEntity(2)
            gmsh.model.mesh.addElementsByType(surf, 3, [], (faces[name] + 1).ravel())
            gmsh.model.addPhysicalGroup(2, [surf], name=name)
        gmsh.model.addPhysicalGroup(3, [vol], name="myocardium")
        gmsh.option.setNumber("Mesh.MshFileVersion", 4.1)
        gmsh.option.setNumber("Mesh.Binary", 1)
        gmsh.write(os.fspath(path))
    finally:
        if own:
            gmsh.finalize()
        else:
            gmsh.model.remove()
    return len(hexes)


def create_ellipsoid(shell, comm=None, msh_path=None, name="ellipsoid"):
    """The mesh of ``shell`` (an EllipsoidShell), distributed over ``comm``.

    Labels: faces ``endo``, ``epi``, ``base``; cells ``myocardium``.  The .msh file is
    written to ``msh_path`` (kept) or to a temporary directory (removed).  Bad parameters
    raise MeshError on every rank.  The mesh gets the attribute ``shell``.
    """
    comm = comm or PETSc.COMM_WORLD
    mpi = comm.tompi4py()
    shell.validate()
    tmpdir = None
    error = None
    if mpi.rank == 0:
        if msh_path is None:
            tmpdir = tempfile.TemporaryDirectory(prefix="plexem-ellipsoid-")
            msh_path = os.path.join(tmpdir.name, f"{name}.msh")
        try:
            write_ellipsoid_msh(shell, msh_path)
        except MeshError as exc:
            error = str(exc)
        except Exception as exc:  # gmsh raises plain Exceptions; other ranks must not hang
            error = f"ellipsoid: gmsh failed to build the mesh: {type(exc).__name__}: {exc}"
    error = mpi.bcast(error, root=0)
    try:
        if error:
            raise MeshError(error)
        mesh = read_mesh(msh_path if mpi.rank == 0 else "", comm=comm, name=name)
    finally:
        if tmpdir is not None:
            tmpdir.cleanup()
    require_ventricle_labels(mesh)
    mesh.shell = shell
    return mesh


def require_ventricle_labels(mesh):
    """MeshError (on every rank) unless the mesh has non-empty boundary labels endo, epi
    and base."""
    missing = []
    for lname in ELLIPSOID_LABELS:
        has = mesh.comm.allreduce(int(mesh.dm.hasLabel(lname)
                                      and mesh.dm.getStratumSize(lname, 1) > 0))
        if not has:
            missing.append(lname)
    if missing:
        present = [n for n in mesh.label_names()
                   if n not in ("depth", "celltype", "Face Sets", "Cell Sets")]
        raise MeshError(f"{mesh.name}: a ventricle mesh needs the boundary labels "
                        f"{', '.join(ELLIPSOID_LABELS)}; missing: {', '.join(missing)} "
                        f"(labels present: {', '.join(present) or 'none'})")


# -- presets ------------------------------------------------------------------------------
# Edge lengths giving about the paper's 13,793 and 86,264 hexahedra (its stated h = 0.104
# and 0.052 cm do not match those counts for cells of edge h: the wall volume, 102 cm^3,
# would hold ~91,000 cubes of edge 0.104).
PAPER_SIZES = {"coarse": 0.21, "fine": 0.1125}

PRESETS = {
    # Height 6.8 = c_epi (base at the equator), diameter 6.6 = 2 a_epi, apex wall
    # 0.5 = c_epi - c_endo, equatorial wall 1.3 = a_epi - a_endo.
    "paper": dict(endo=(2.0, 6.3), epi=(3.3, 6.8), base=0.0, axis="y",
                  size=PAPER_SIZES["coarse"]),
    # Land et al. (2015), problem 3: mm.
    "benchmark": dict(endo=(7.0, 17.0), epi=(10.0, 20.0), base=5.0, axis="z", size=1.0),
}


def preset(name, **overrides):
    """The EllipsoidShell of preset ``name`` with some fields replaced."""
    if name not in PRESETS:
        raise MeshError(f"ellipsoid: unknown preset '{name}' (known: {', '.join(PRESETS)})")
    params = dict(PRESETS[name])
    params.update({k: v for k, v in overrides.items() if v is not None})
    params["endo"] = tuple(float(x) for x in params["endo"])
    params["epi"] = tuple(float(x) for x in params["epi"])
    return EllipsoidShell(**params)


# -- cavity volume ------------------------------------------------------------------------
def cavity_volume(mesh, displacement=None):
    """Volume of the cavity bounded by the (displaced) endocardium and the base (collective).

    ``displacement``: nodal displacement of the local vertices (nverts x 3), or None.  The
    cavity is closed by the cone from x0, the mean of the displaced endocardial rim
    (vertices on both endo and base), to the rim; then
        V = -1/3 int_endo (x - x0) . n dA
    (n the myocardium's outward normal, pointing into the cavity), because (x - x0) . n = 0
    on the cone.  If the rim stays in a plane the cone is the flat lid of the base plane.
    The bilinear faces are integrated exactly (2 x 2 Gauss points).
    """
    x = mesh.coordinates if displacement is None else mesh.coordinates + np.asarray(
        displacement, dtype=float).reshape(mesh.coordinates.shape)
    rim = np.intersect1d(_label_vertices(mesh, "endo"), _label_vertices(mesh, "base"))
    owned = rim[mesh.vertex_owned[rim]]
    from mpi4py import MPI

    acc = np.concatenate([x[owned].sum(axis=0), [len(owned)]])
    mesh.comm.Allreduce(MPI.IN_PLACE, acc, op=MPI.SUM)
    if acc[3] == 0:
        raise MeshError(f"{mesh.name}: the endocardium and the base share no vertices "
                        "(no rim to close the cavity)")
    x0 = acc[:3] / acc[3]
    cells, lfaces = mesh.boundary_faces("endo")
    quads = x[mesh.cell_vertices[cells][np.arange(len(cells))[:, None], HEX_FACES[lfaces]]]
    quads = quads - x0  # nfaces x 4 x 3, counter-clockwise seen from outside the cell
    g = 1.0 / math.sqrt(3.0)
    local = 0.0
    for xi in (-g, g):
        for eta in (-g, g):
            w = np.array([(1 - xi) * (1 - eta), (1 + xi) * (1 - eta), (1 + xi) * (1 + eta),
                          (1 - xi) * (1 + eta)]) / 4
            dxi = np.array([-(1 - eta), (1 - eta), (1 + eta), -(1 + eta)]) / 4
            deta = np.array([-(1 - xi), -(1 + xi), (1 + xi), (1 - xi)]) / 4
            p = np.einsum("a,fai->fi", w, quads)
            nda = np.cross(np.einsum("a,fai->fi", dxi, quads),
                           np.einsum("a,fai->fi", deta, quads))
            local += float(np.einsum("fi,fi->", p, nda))
    return -mesh.comm.allreduce(local) / 3.0


def _label_vertices(mesh, lname):
    """Sorted local vertex indices in the closure of the faces of label ``lname``."""
    from plexem.mesh import _bulk

    return _bulk.closure_vertex_set(mesh.dm, stratum(mesh.dm, lname)) - mesh.vstart
