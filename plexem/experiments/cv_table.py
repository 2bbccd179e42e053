"""Driver for the paper's conduction-velocity table (run/cv_table): runs run/cv_strip.opts
for every (temperature, resolution, diffusion setting) as separate plexem processes (two at
a time on two cores), then writes the table beside the paper's values.

Paper, table 4.1 (m/s), columns (h, dt) = (0.025, 0.03), (0.0125, 0.0075), (0.006, 0.00125).
"""

import argparse
import json
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor

PAPER = {33: (0.356, 0.377, 0.422), 35: (0.428, 0.435, 0.441), 37: (0.439, 0.447, 0.453),
         39: (0.442, 0.450, 0.448), 41: (0.443, 0.451, 0.451)}
RESOLUTIONS = [(0.025, 0.03), (0.0125, 0.0075)]
SETTINGS = {"table": ("2.2", "0", "0"), "default": ("0.85", "0.09", "0.01")}
TEMPERATURES = (33, 35, 37, 39, 41)


def _case(out, setting, t, h, dt):
    d0, d1, d2 = SETTINGS[setting]
    case_dir = os.path.join(out, f"{setting}_T{t}_h{h}_dt{dt}")
    summary = os.path.join(case_dir, "summary.json")
    if not os.path.exists(summary):  # finished cases are kept: the driver can resume
        cmd = [sys.executable, "-m", "plexem", "-options_file", "run/cv_strip.opts",
               "-temperature", str(t), "-mesh_size", str(h), "-dt", str(dt),
               "-diffusion_d0", d0, "-diffusion_d1", d1, "-diffusion_d2", d2,
               "-output_dir", case_dir]
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode:
            raise RuntimeError(f"{' '.join(cmd)} failed:\n{r.stderr}")
        print(r.stdout.strip(), flush=True)
    with open(summary) as fh:
        return json.load(fh)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("output_dir", nargs="?", default="output/cv_table")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--resolutions", choices=("coarse", "all"), default="all")
    args = ap.parse_args(argv)
    res = RESOLUTIONS[:1] if args.resolutions == "coarse" else RESOLUTIONS
    cases = [(s, t, h, dt) for s in SETTINGS for (h, dt) in res for t in TEMPERATURES]
    os.makedirs(args.output_dir, exist_ok=True)
    with ThreadPoolExecutor(args.jobs) as pool:
        results = list(pool.map(lambda c: _case(args.output_dir, *c), cases))
    table = {}
    for (s, t, h, dt), r in zip(cases, results):
        table.setdefault(s, {}).setdefault(str(t), {})[f"{h},{dt}"] = r["conduction_velocity"]
    _write(args.output_dir, table, res)


def _write(out, table, res):
    from plexem.io.summary import write_text_atomic

    lines = ["# Conduction velocity (m/s): plexem beside the paper's table 4.1", ""]
    head = "| T (degC) | " + " | ".join(
        f"{s} h={h} dt={dt}" for s in table for (h, dt) in res) + " | " + " | ".join(
        f"paper h={h} dt={dt}" for (h, dt) in res) + " |"
    lines += [head, "|" + "---|" * (head.count("|") - 1)]
    for t in TEMPERATURES:
        row = [f"{table[s][str(t)][f'{h},{dt}']:.3f}" for s in table for (h, dt) in res]
        paper = [f"{PAPER[t][k]:.3f}" for k in range(len(res))]
        lines.append(f"| {t} | " + " | ".join(row + paper) + " |")
    write_text_atomic(os.path.join(out, "cv_table.md"), "\n".join(lines) + "\n")
    write_text_atomic(os.path.join(out, "cv_table.json"),
                      json.dumps({"plexem": table, "paper": PAPER}, indent=2) + "\n")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    for s, marker in zip(table, "os"):
        for k, (h, dt) in enumerate(res):
            ax.plot(TEMPERATURES, [table[s][str(t)][f"{h},{dt}"] for t in TEMPERATURES],
                    marker=marker, ls="-" if k == 0 else "--",
                    label=f"plexem {s}, h={h}, dt={dt}")
    for k, (h, dt) in enumerate(res):
        ax.plot(TEMPERATURES, [PAPER[t][k] for t in TEMPERATURES], "k" + ("-" if k == 0
                else "--"), marker="x", label=f"paper, h={h}, dt={dt}")
    ax.set_xlabel("temperature (degC)")
    ax.set_ylabel("conduction velocity (m/s)")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(os.path.join(out, "cv_table.png"), dpi=130)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
