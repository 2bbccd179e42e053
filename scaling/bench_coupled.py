"""The coupled solver's benchmark: run/em_verify.opts (to 40 ms, 1,334 EP steps, 266
mechanics solves) on 1 rank and on 2 (mpirun), through the command line.

    python scaling/bench_coupled.py -output_dir DIR [-ranks 1,2] [-t_end 40]

Writes DIR/bench.json: per rank count the time loop's wall seconds (``wall_seconds``; the
set-up apart in ``setup_seconds``), ``ep_seconds``, ``mechanics_seconds``,
``output_seconds``, ``newton_per_mechanics_solve``, ``ksp_per_newton``, ``peak_memory_mb``
(the largest resident set of a rank), the speed-up of 2 ranks over 1, and the machine.
Extra arguments go to plexem (e.g. other -mech_* settings).  Each run's own output stays
in DIR/np<N>/.
"""

import argparse
import json
import os
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
KEYS = ("wall_seconds", "setup_seconds", "ep_seconds", "mechanics_seconds", "output_seconds",
        "newton_per_mechanics_solve", "ksp_per_newton", "peak_memory_mb", "mechanics_solves",
        "steps", "max_displacement", "norm_u", "norm_v")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], prefix_chars="-")
    parser.add_argument("-output_dir", required=True)
    parser.add_argument("-ranks", default="1,2")
    parser.add_argument("-t_end", default="40")
    args, extra = parser.parse_known_args()
    try:
        ranks = [int(r) for r in args.ranks.split(",")]
    except ValueError:
        parser.error(f"-ranks {args.ranks}: expected comma-separated rank counts")
    if not ranks or min(ranks) < 1:
        parser.error(f"-ranks {args.ranks}: rank counts must be positive")
    os.makedirs(args.output_dir, exist_ok=True)
    sys.path.insert(0, HERE)
    from machine import dgemm_gflops, openblas_core

    result = {"case": "run/em_verify.opts", "t_end": float(args.t_end), "extra": extra,
              "machine": {"cpus": os.cpu_count(), "openblas_core": openblas_core(),
                          "dgemm_gflops": dgemm_gflops()}, "runs": {}}
    for n in ranks:
        out = os.path.join(args.output_dir, f"np{n}")
        cmd = [sys.executable, "-m", "plexem", "-options_file", "run/em_verify.opts",
               "-t_end", args.t_end, "-png", "0", "-progress_every", "0", *extra,
               "-output_dir", out]
        if n > 1:
            cmd = ["mpirun", "-n", str(n), *cmd]
        r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
        if r.returncode != 0:
            sys.exit(f"bench_coupled: the run on {n} rank(s) failed:\n{r.stderr[-3000:]}")
        with open(os.path.join(out, "summary.json")) as fh:
            s = json.load(fh)
        result["runs"][str(n)] = {k: s[k] for k in KEYS}
        print(f"{n} rank(s): " + ", ".join(f"{k} {s[k]:.4g}" for k in KEYS), flush=True)
    if "1" in result["runs"] and "2" in result["runs"]:
        result["speedup_2_over_1"] = result["runs"]["1"]["wall_seconds"] / \
            result["runs"]["2"]["wall_seconds"]
    path = os.path.join(args.output_dir, "bench.json")
    with open(path + ".tmp", "w") as fh:
        json.dump(result, fh, indent=2, sort_keys=True)
    os.replace(path + ".tmp", path)
    print(f"written {path}")


if __name__ == "__main__":
    main()
