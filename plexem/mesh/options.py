"""The mesh of an experiment, from options.

  -mesh_type box|ring|file          (default box)
  -mesh_box_faces nx,ny,nz          cells of the box (default 8,8,8)
  -mesh_box_lower x,y,z / -mesh_box_upper x,y,z  corners (default unit cube)
  -mesh_size h                      target edge length of the ring (default 0.0625 cm)
  -mesh_file path                   a .msh or any hexahedral mesh meshio reads
Partitioning: -petscpartitioner_type (see plexem.mesh.build.distribute).
``refinement`` k halves the cell size k times (box: faces * 2^k, ring: size / 2^k); a file
mesh cannot be refined that way.
"""

from plexem import options
from plexem.mesh.build import create_box
from plexem.mesh.core import MeshError

MESH_TYPES = ("box", "ring", "file")


def mesh_from_options(refinement=0, prefix="mesh_", default_type="box"):
    """Build (and distribute) the mesh described by the options."""
    kind = options.get_string(prefix + "type", default_type, choices=MESH_TYPES)
    scale = 2 ** refinement
    if kind == "box":
        faces = options.get_int_list(prefix + "box_faces", [8, 8, 8], length=3, minimum=1)
        lower = options.get_real_list(prefix + "box_lower", [0.0, 0.0, 0.0], length=3)
        upper = options.get_real_list(prefix + "box_upper", [1.0, 1.0, 1.0], length=3)
        return create_box([f * scale for f in faces], lower, upper)
    if kind == "ring":
        from plexem.mesh.ring import create_ring

        size = options.get_real(prefix + "size", 0.0625, positive=True)
        return create_ring(size=size / scale)
    path = options.get_string(prefix + "file")
    if not path:
        raise MeshError(f"-{prefix}type file needs -{prefix}file PATH")
    if refinement:
        raise MeshError(f"-{prefix}file {path}: a mesh read from a file cannot be refined "
                        "for a convergence study")
    from plexem.mesh.importer import read_mesh

    return read_mesh(path)
