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


# -- options files -----------------------------------------------------------------------------
def test_missing_options_file(tmp_path):
    r = _fails(["-options_file", "run/nonexistent.opts", "-output_dir", str(tmp_path)],
               "-options_file run/nonexistent.opts", "no such file")
    assert "error code" not in r.stderr, r.stderr


def test_missing_options_file_named_in_another(tmp_path):
    outer = tmp_path / "outer.opts"
    missing = str(tmp_path / "nowhere.opts")
    outer.write_text(f"-experiment poisson_mms\n# solver settings\n-options_file {missing}\n")
    r = _fails(["-options_file", str(outer), "-output_dir", str(tmp_path)],
               missing, "no such file", f"named in {outer}")
    assert "error code" not in r.stderr, r.stderr


def test_options_file_that_is_a_directory(tmp_path):
    _fails(["-options_file", "run", "-output_dir", str(tmp_path)], "-options_file run",
           "is a directory")


def test_options_file_without_a_name():
    _fails(["-experiment", "poisson_mms", "-options_file"], "-options_file", "file name")


def test_unreadable_options_file():
    # Root reads any file: then the run is made as 'nobody', for whom the file is unreadable.
    import os
    import pwd
    import shutil
    import subprocess
    import sys
    import tempfile

    from helpers import ROOT

    user = pwd.getpwnam("nobody").pw_name if os.geteuid() == 0 else None
    if user is not None:
        # 'nobody' must reach the interpreter and the sources: not so in a checkout below a
        # private directory (mktemp -d makes it 0700).
        try:
            reachable = subprocess.run([sys.executable, "-c", "import plexem"], cwd="/",
                                       capture_output=True, timeout=120, user=user,
                                       env=dict(os.environ, PYTHONPATH=ROOT)).returncode == 0
        except PermissionError:
            reachable = False
        if not reachable:
            pytest.skip(f"user 'nobody' cannot run {sys.executable} from {ROOT}")
    folder = tempfile.mkdtemp()
    try:
        os.chmod(folder, 0o755)
        path = os.path.join(folder, "secret.opts")
        with open(path, "w") as fh:
            fh.write("-experiment poisson_mms\n")
        os.chmod(path, 0)
        r = subprocess.run([sys.executable, "-m", "plexem", "-options_file", path], cwd=ROOT,
                           capture_output=True, text=True, timeout=120, user=user)
    finally:
        shutil.rmtree(folder)
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert "Traceback" not in r.stderr, r.stderr
    assert path in r.stderr and "cannot read it" in r.stderr, r.stderr


# -- options checked before the run -------------------------------------------------------------
def _steps_shown(stdout):
    """The time steps a -*_ts_monitor printed ('N TS dt ...', N > 0: a completed step)."""
    return [line for line in stdout.splitlines()
            if " TS dt " in line and not line.lstrip().startswith("0 TS")]


# A monodomain run of 10^5 steps: a misspelt option must stop it before its time loop.
LONG_EP = ["-options_file", "run/monodomain.opts", "-mesh_box_faces", "4,4,1",
           "-t_end", "3000", "-output_every", "0", "-ep_ts_monitor"]


@pytest.mark.parametrize("opt", [
    "-temprature",  # the experiment's own option
    "-mech_load_steps",  # a solver prefix this experiment has no solver for
    "-ep_ksp_typo",  # a prefixed option of the EP solver
    "-ep_sub_pc_typ",  # block Jacobi's sub-solver, read only when the solver is set up
])
def test_misspelt_option_stops_the_run_before_its_time_steps(tmp_path, opt):
    r = _fails([*LONG_EP, opt, "4", "-output_dir", str(tmp_path)], opt, "unknown or unused")
    assert _steps_shown(r.stdout) == [], r.stdout[-2000:]


def test_options_read_when_the_solver_is_set_up_or_ends_are_not_flagged(tmp_path):
    # Block Jacobi's sub-solver is read at the first linear solve, -ep_ts_view when the run
    # ends: neither may count as unused before.
    r = run_plexem(["-options_file", "run/cv_strip.opts", "-cv_length", "1", "-cv_points",
                    "0.4,0.6", "-ep_sub_pc_type", "ilu", "-ep_ts_view",
                    "-output_dir", str(tmp_path)])
    assert r.returncode == 0, r.stderr
    assert "TS Object" in r.stdout


@pytest.mark.parametrize("opt", ["-beam_presure", "-mech_ksp_typo"])
def test_misspelt_option_stops_the_mechanics_before_its_first_level(tmp_path, opt):
    r = _fails(["-options_file", "run/beam.opts", "-mesh_box_faces", "10,1,1",
                "-beam_refinements", "2", opt, "1", "-output_dir", str(tmp_path)], opt)
    assert "[beam] level" not in r.stdout, r.stdout


def test_misspelt_fibre_solver_option(tmp_path):
    r = _fails(["-options_file", "run/lv_fibres.opts", "-ellipsoid_preset", "benchmark",
                "-mesh_size", "2", "-fib_ksp_typo", "1", "-output_dir", str(tmp_path)],
               "-fib_ksp_typo")
    assert "[lv_fibres]" not in r.stdout and not (tmp_path / "summary.json").exists()


@pytest.mark.parametrize("ranks", [1, 2])
def test_misspelt_single_cell_option_stops_its_time_steps(tmp_path, ranks):
    # On 2 ranks rank 0 integrates alone: the others must stop with it, not wait.
    r = run_plexem(["-options_file", "run/single_cell.opts", "-cell_ts_monitor",
                    "-cell_ts_typo", "1", "-output_dir", str(tmp_path)], ranks=ranks,
                   timeout=300)
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert "Traceback" not in r.stderr and r.stderr.count("-cell_ts_typo") == 1, r.stderr
    assert _steps_shown(r.stdout) == [], r.stdout[-2000:]
