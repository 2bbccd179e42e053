"""Templates of pointwise kernels that are generic over a law (plexem.slots; specialised by
plexem.fem.codegen.specialise, since numba cannot cache a kernel that takes the law's
function as an argument).

stress_kernels   the Kirchhoff stress and its tangent for a strain-energy law
                 (``material_energy``: plexem.physics.materials)
mms_kernels      the manufactured solution's load and error kernels for a stress kernel
                 (``stress_kernel``: stress_kernels' stress_residual)
"""
