"""plexem's command line: ``plexem -options_file run/X.opts -output_dir DIR [-option value]``.

The options file names the experiment (-experiment NAME) and every setting; anything on the
command line overrides it.  Options that nobody reads are an error, found before the first
solve or time step (plexem.options: the experiment's own options and every solver's once it
has set up) and once more at the end.  Errors in the input end the run with a one-line
message naming the option or file, and exit status 2; a solver divergence with status 3.
"""

import os
import sys


def main(argv=None):
    argv = list(sys.argv if argv is None else argv)
    err = options_file_error(argv[1:])
    if err:  # PETSc would stop in PetscInitialize with a bare error code
        if _launcher_rank() == 0:
            print(f"plexem: error: {err}", file=sys.stderr, flush=True)
        return 2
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
        options.early_checks(True)
        run(output_dir, comm)
        options.check_unused(comm)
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


def _launcher_rank():
    """This process's rank from the MPI launcher's environment (MPI is not started yet)."""
    for key in ("OMPI_COMM_WORLD_RANK", "PMIX_RANK", "PMI_RANK", "SLURM_PROCID"):
        if os.environ.get(key, "").isdigit():
            return int(os.environ[key])
    return 0


def options_file_error(args):
    """Why PETSc could not read the -options_file files of ``args`` (the command line without
    the program), and of the files they name, recursively; None if it can.  Parsed as PETSc
    does: a key -options_file takes the next argument (or, in a file, the line's second
    token, after '#' comments are cut) as a path relative to the working directory."""
    return _files_error(args, None, set())


def _files_error(args, parent, seen):
    where = f" (named in {parent})" if parent else ""
    for i, arg in enumerate(args):
        key = arg.lower()
        if key not in ("-options_file", "-options_file_yaml"):
            continue
        if i + 1 == len(args) or args[i + 1].startswith("-"):
            return f"{arg}{where}: needs a file name"
        path = args[i + 1]
        if "$" in path:  # PETSc substitutes ${PETSC_DIR} and the like: let it
            continue
        try:
            with open(path, errors="replace") as fh:
                text = fh.read()
        except IsADirectoryError:
            return f"{arg} {path}{where}: is a directory, not an options file"
        except FileNotFoundError:
            return f"{arg} {path}{where}: no such file"
        except OSError as exc:
            return f"{arg} {path}{where}: cannot read it ({exc.strerror or exc})"
        real = os.path.realpath(path)
        if key == "-options_file_yaml" or real in seen or \
                path.lower().endswith((".yaml", ".yml", ".json")):
            continue
        seen.add(real)
        for line in text.splitlines():
            tokens = line.split("#", 1)[0].split()
            if tokens and tokens[0].lower() == "-options_file":
                err = _files_error(tokens[:2] if len(tokens) > 1 else tokens[:1], path, seen)
                if err:
                    return err
    return None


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
