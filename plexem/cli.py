"""plexem's command line: ``plexem -options_file run/X.opts -output_dir DIR [-option value]``.

The options file names the experiment (-experiment NAME) and every setting; anything on the
command line overrides it.  Options that nobody reads are an error (-options_left is on).
Errors in the input end the run with a one-line message naming the option or file, and
exit status 2; a solver divergence with status 3.
"""

import sys


def main(argv=None):
    argv = list(sys.argv if argv is None else argv)
    import plexem

    try:
        import petsc4py

        petsc4py.init(argv)  # before anything imports petsc4py.PETSc: argv must reach PETSc
        plexem.check_dependencies()
    except (ImportError, plexem.DependencyError) as exc:
        print(f"plexem: error: {exc}", file=sys.stderr)
        return 2
    from plexem.petsc import init

    PETSc = init(argv)
    from mpi4py import MPI

    from plexem import options
    from plexem.experiments import get
    from plexem.fem.probes import ProbeError
    from plexem.mesh.core import MeshError
    from plexem.solvers.nonlinear import SolverDivergedError

    comm = MPI.COMM_WORLD
    collective = (options.OptionError, MeshError, ProbeError)
    try:
        name = options.get_string("experiment")
        if not name:
            raise options.OptionError("-experiment NAME is required (usually from "
                                      "-options_file run/NAME.opts)")
        output_dir = options.get_string("output_dir", f"output/{name}")
        run = get(name)
        _make_output_dir(output_dir, comm)
        run(output_dir, comm)
        options.check_unused()
    except collective as exc:
        if comm.rank == 0:
            print(f"plexem: error: {exc}", file=sys.stderr, flush=True)
        return 2
    except (SolverDivergedError, FileNotFoundError, ValueError) as exc:
        print(f"plexem: error (rank {comm.rank}): {exc}", file=sys.stderr, flush=True)
        if comm.size > 1:
            comm.Abort(3)
        return 3
    PETSc.garbage_cleanup() if hasattr(PETSc, "garbage_cleanup") else None
    return 0


def _make_output_dir(path, comm):
    import pathlib

    from plexem.options import OptionError

    err = None
    if comm.rank == 0:
        try:
            pathlib.Path(path).mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            err = f"-output_dir {path}: cannot create it ({exc.strerror})"
    err = comm.bcast(err)
    if err:
        raise OptionError(err)


if __name__ == "__main__":
    sys.exit(main())
