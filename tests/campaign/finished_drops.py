"""Test-only: an offline campaign whose workers note each drop the moment it finishes computing,
a side channel the campaign index can be checked against after a kill -9.

    PYTHONPATH=<this folder> DROPBENCH_TEST_FINISHED=<file> python -c \\
        "import sys, finished_drops; sys.exit(finished_drops.main(sys.argv[1:]))" FILE OUT WORKERS

The folder is on PYTHONPATH so that the Dask workers (spawned processes) import this module to
unpickle `run_and_note`; each note is one O_APPEND write, whole or absent after a kill.
"""
import os

from bench.sweep import run_case

ENV = "DROPBENCH_TEST_FINISHED"


def key(d: dict) -> tuple:
    """A drop's index key (configuration, height_m, repeat)."""
    return (d["configuration"], float(d["height_m"]), int(d["repeat"]))


def run_and_note(case: dict) -> dict:
    row = run_case(case)
    c, h, k = key(case)
    fd = os.open(os.environ[ENV], os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        os.write(fd, f"{c}|{h!r}|{k}\n".encode())
    finally:
        os.close(fd)
    return row


def noted(path) -> list[tuple]:
    """The keys noted in the side-channel file, in the order the drops finished."""
    if not os.path.exists(path):
        return []
    out = []
    with open(path) as f:
        for line in f:
            c, h, k = line.rstrip("\n").split("|")
            out.append((c, float(h), int(k)))
    return out


def main(argv) -> int:
    from bench.campaign import Runner, load_campaign
    f, out, workers = argv
    Runner(load_campaign(f), out, workers=int(workers), progress=False,
           case_fn=run_and_note).run()
    return 0
