"""Hexahedral meshes on DMPlex: creation, import, distribution, labels, checks."""

from plexem.mesh.core import Mesh, MeshError  # noqa: F401
