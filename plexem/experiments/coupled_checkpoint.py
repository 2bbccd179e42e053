"""Checkpoint and restart of a coupled run (plexem.solvers.coupled) for the experiments that
drive one (plexem.experiments.electromechanics, plexem.experiments.lv_electromechanics), and
its time loop with a solver failure caught (run_to_end_or_failure, completion), so that such
a run still writes its summary before the error ends it.

A checkpoint holds the EP's and the mechanics' checkpoint_state (``ep_*``, ``mech_*``), the
activation times, the coupled solver's log and seconds, the run's options (all but
RESTART_FREE, which do not change the results) and what the experiment adds: arrays in
``data``, JSON-able figures in ``meta``.  A restart refuses a checkpoint written with other
options, naming them.
"""

import numpy as np

from plexem import options
from plexem.io.checkpoint import CheckpointError, read_checkpoint, write_checkpoint
from plexem.solvers.nonlinear import SolverDivergedError

# Options that may differ between a run and its restart (they do not change the results).
RESTART_FREE = ("t_end", "restart", "output_dir", "checkpoint_every", "progress_every",
                "options_left", "log_view", "png")


def run_to_end_or_failure(coupled, t_end, dt, observe, t0, step0):
    """coupled.run from (t0, step0) to t_end with ``observe``; returns (the final time,
    None), or, when a solver diverges, (the time of the last EP step observed, the
    SolverDivergedError)."""
    reached = [t0]

    def watched(c, t):
        reached[0] = t
        return observe(c, t)

    try:
        return coupled.run(t_end, dt, watched, t0=t0, step0=step0), None
    except SolverDivergedError as err:
        return reached[0], err


def completion(coupled, failure):
    """The summary's ``complete`` and ``failure`` (the failed EP step, its time and the
    message) after run_to_end_or_failure."""
    return {"complete": failure is None,
            "failure": None if failure is None else {
                "step": coupled.step, "time": coupled.time, "message": str(failure)}}


def run_options():
    """The options of this run (name -> value), for checkpoints and the restart check."""
    out = {}
    for name, value in options.PETSc.Options().getAll().items():
        if name not in RESTART_FREE and not name.endswith(("_monitor", "_view")):
            out[name] = value
    return out


def write_coupled_checkpoint(output_dir, coupled, activation, data=None, meta=None):
    """The whole state of ``coupled`` and ``activation`` (ActivationTimes), plus the
    experiment's ``data`` ({name: array}) and ``meta`` ({name: JSON-able}), crash-safely to
    output_dir/checkpoint.h5 (collective)."""
    ep_state = coupled.ep.checkpoint_state()
    ms_state = coupled.mechanics.checkpoint_state()
    vertex = {**{f"ep_{k}": v for k, v in ep_state["vertex"].items()},
              **{f"mech_{k}": v for k, v in ms_state["vertex"].items()},
              "activation_time": activation.vertex_field()}
    cell = {f"mech_{k}": v for k, v in ms_state["cell"].items()}
    arrays = {**{f"ep_{k}": v for k, v in ep_state["data"].items()},
              **{f"mech_{k}": v for k, v in ms_state["data"].items()},
              "activation_previous_time": np.array([activation.last_time()]),
              **(data or {})}
    figures = {"options": run_options(), "mechanics_log": coupled.mechanics_log,
               "seconds": coupled.seconds, **(meta or {})}
    write_checkpoint(output_dir, coupled.ep.mesh, coupled.step, coupled.time, vertex, cell,
                     arrays, figures)


def restore_coupled_checkpoint(directory, coupled, activation, tag):
    """Put ``coupled`` and ``activation`` in the state of directory's checkpoint and return
    it (its ``data`` and ``meta`` hold the experiment's own); ``tag`` prefixes the message
    on rank 0.  Raises OptionError for a missing or unusable checkpoint or one written with
    other options."""
    try:
        ck = read_checkpoint(directory, coupled.ep.mesh)
    except CheckpointError as exc:
        raise options.OptionError(str(exc)) from None
    mine, theirs = run_options(), ck.meta.get("options", {})
    differ = sorted(k for k in set(mine) | set(theirs) if mine.get(k) != theirs.get(k))
    if differ:
        shown = ", ".join(f"-{k} ({theirs.get(k)!r} there, {mine.get(k)!r} here)"
                          for k in differ[:6])
        raise options.OptionError(f"-restart {directory}: the checkpoint was written with other "
                                  f"options: {shown}")

    def pick(prefix, table):
        return {k[len(prefix):]: v for k, v in table.items() if k.startswith(prefix)}

    coupled.restore_state({"vertex": pick("ep_", ck.vertex), "data": pick("ep_", ck.data)},
                          {"vertex": pick("mech_", ck.vertex), "cell": pick("mech_", ck.cell),
                           "data": pick("mech_", ck.data)})
    activation.restore(ck.vertex["activation_time"][:, 0],
                       float(ck.data["activation_previous_time"][0]))
    coupled.mechanics_log = list(ck.meta.get("mechanics_log", []))
    coupled.seconds.update(ck.meta.get("seconds", {}))
    if coupled.ep.mesh.comm.rank == 0:
        print(f"[{tag}] restarted from {directory}: step {ck.step}, t = {ck.time:g} ms",
              flush=True)
    return ck
