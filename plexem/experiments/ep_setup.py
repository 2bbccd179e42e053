"""Building the EP parts of an experiment from options (shared by the EP experiments).

  -temperature T                        uniform temperature in degC (default 37)
  -temperature_field NAME               uniform | sheet_gradient | radial | cold_spot | file
  -temperature_file PATH.xdmf -temperature_file_field NAME   (for NAME = file; the file must
                                        be written by plexem on the same mesh)
  -fibre_direction x,y,z                constant fibre direction f0 (default 1,0,0)
  -karma_*, -activation_*, -diffusion_* the model parameters (plexem.physics)
  -stimuli s1,s2 and -s1_* ...          stimulus pulses (plexem.solvers.stimulus)
"""

import numpy as np

from plexem import options
from plexem.mesh.positions import rows_by_position
from plexem.physics import temperature as tfields
from plexem.physics.activation import ACTIVATION
from plexem.physics.diffusion import DIFFUSION
from plexem.physics.karma import KARMA
from plexem.solvers.ep import EPSolver, parameter_values
from plexem.solvers.stimulus import pulses_from_options

TEMPERATURE_FIELDS = tuple(sorted(tfields.FIELDS)) + ("file",)


def temperature_from_options(mesh):
    """Nodal temperature (local vertices) from the -temperature* options."""
    name = options.get_string("temperature_field", "uniform")
    if name not in TEMPERATURE_FIELDS:
        raise options.OptionError(f"-temperature_field: unknown temperature field '{name}' "
                                  f"(known: {', '.join(TEMPERATURE_FIELDS)})")
    value = options.get_real("temperature", 37.0)
    if name == "file":
        path = options.get_string("temperature_file")
        if not path:
            raise options.OptionError("-temperature_field file needs -temperature_file PATH")
        field = options.get_string("temperature_file_field", "T")
        temp = _temperature_from_file(mesh, path, field)
    else:
        temp = tfields.field(name, mesh.coordinates, value)
    if not np.all(np.isfinite(temp)):
        raise options.OptionError(f"-temperature_field {name}: the field is not finite")
    return temp


def _temperature_from_file(mesh, path, field):
    """Vertex field ``field`` of the last step of a plexem XDMF file, matched by coordinates."""
    import os

    from plexem.io.xdmf import read_xdmf

    if not os.path.exists(path):
        raise options.OptionError(f"-temperature_file {path}: no such file")
    try:
        series = read_xdmf(path)
        if field not in series.field_names:
            raise options.OptionError(f"-temperature_file {path}: no field '{field}' (fields: "
                                      f"{', '.join(series.field_names)})")
        vals = series.field(field, -1)[:, 0]
    except (OSError, KeyError, ValueError) as exc:
        if isinstance(exc, options.OptionError):
            raise
        raise options.OptionError(f"-temperature_file {path}: cannot read it ({exc})") from None
    idx = rows_by_position(series.geometry, mesh.coordinates)
    missing = mesh.comm.allreduce(int((idx < 0).sum()))
    if missing:
        raise options.OptionError(f"-temperature_file {path}: {missing} mesh vertices are not "
                                  "in the file (it must be written on the same mesh)")
    return vals[idx]


def ep_from_options(mesh, prefix="ep_", reactions=True, deformation=None, fibres=None):
    """An EPSolver on ``mesh`` configured by the options (see the module docstring);
    ``fibres``: f0 per cell or per vertex, instead of the constant -fibre_direction."""
    if fibres is None:
        fibre = np.asarray(options.get_real_list("fibre_direction", [1.0, 0.0, 0.0],
                                                 length=3))
        norm = np.linalg.norm(fibre)
        if not norm > 0:
            raise options.OptionError("-fibre_direction must be a non-zero vector")
        fibres = np.tile(fibre / norm, (mesh.num_cells, 1))
    return EPSolver(mesh, temperature_from_options(mesh), pulses_from_options(),
                    karma=parameter_values(KARMA), activation=parameter_values(ACTIVATION),
                    diffusion=parameter_values(DIFFUSION), fibres=fibres,
                    deformation=deformation, prefix=prefix, reactions=reactions)
