"""Templates of the compiled assembly loops: importable modules whose kernels and
compile-time constants are slots (plexem.slots) that plexem.fem.codegen.specialise binds.

pointwise   loops over kernels of PETSc's pointwise signature (plexem.fem.loops)
mixed       the condensed loops of a displacement-pressure formulation (plexem.fem.mixed)
"""
