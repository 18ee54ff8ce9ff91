#!/usr/bin/env python3
"""Keeps, from a libFuzzer merge, only the inputs that add a new coverage edge (README.md).

`cargo fuzz cmin` keeps every input that adds a *feature* (an edge or a new hit-count bucket
of one), which for these readers is hundreds of files and megabytes. The merge control file
lists, for each input in merge order (smallest first), the edges it was first to reach
(`COV <index> <edge>...`); the inputs with at least one such edge cover every edge of the
whole corpus. Usage: pick_edges.py CONTROL_FILE OUT_DIR"""
import os
import shutil
import sys


def main() -> None:
    control, out = sys.argv[1], sys.argv[2]
    lines = open(control).read().split("\n")
    n = int(lines[0])
    files = lines[2:2 + n]
    keep = set()
    for line in lines[2 + n:]:
        parts = line.split()
        if len(parts) > 2 and parts[0] == "COV":
            keep.add(int(parts[1]))
    os.makedirs(out, exist_ok=True)
    total = 0
    for i in sorted(keep):
        shutil.copy(files[i], out)
        total += os.path.getsize(files[i])
    print(f"{len(keep)} of {n} inputs, {total} bytes")


if __name__ == "__main__":
    main()
