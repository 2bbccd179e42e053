"""summary.json and other small result files, written atomically by rank 0."""

import json
import os
import pathlib


def write_text_atomic(path, text):
    """Write ``text`` to ``path`` through a temporary file and a rename (never half-written)."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "w") as fh:
        fh.write(text)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def write_summary(output_dir, data, comm, name="summary.json"):
    """Rank 0 writes ``data`` as JSON to output_dir/name; returns the path on every rank."""
    path = pathlib.Path(output_dir) / name
    if comm.rank == 0:
        write_text_atomic(path, json.dumps(data, indent=2, sort_keys=True) + "\n")
    comm.Barrier()
    return path
