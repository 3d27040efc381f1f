"""What the benchmark scripts share: writing one section of docs/benchmarks.md (leaving the others alone), and
running a script or a child process so that Ctrl-C ends it in one line."""

from __future__ import annotations

import platform
import re
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from monodiff9d.io import atomic_write_text

DOCS = Path(__file__).resolve().parents[1] / "docs" / "benchmarks.md"
HEADER = (
    "# Benchmarks\n\n"
    "Measured by the scripts in `benchmarks/` (each rewrites only its own section). "
    "Speed targets live here, never in timed tests.\n"
)


def machine() -> str:
    import os

    import torch

    return (
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
        f"numpy {np.__version__}, torch {torch.__version__}"
    )


def update_section(name: str, body: str, path: Path = DOCS) -> None:
    """Replace (or append) the section between ``<!-- name:begin -->`` and ``<!-- name:end -->``."""
    text = path.read_text() if path.exists() else HEADER
    block = f"<!-- {name}:begin -->\n{body.rstrip()}\n<!-- {name}:end -->"
    pattern = re.compile(rf"<!-- {re.escape(name)}:begin -->.*?<!-- {re.escape(name)}:end -->", re.S)
    text = pattern.sub(lambda _: block, text) if pattern.search(text) else text.rstrip() + "\n\n" + block + "\n"
    atomic_write_text(path, text)


def median_time(fn: Callable[[], object], repeats: int) -> float:
    """Median wall time of ``repeats`` calls of ``fn`` after one warm-up call, seconds."""
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def run_main(main: Callable[[], int], name: str, kept: str = "docs/benchmarks.md left unchanged") -> int:
    """Run a benchmark script's ``main``. Ctrl-C (or a training run's SIGTERM) is one line saying what was kept,
    and the shell's exit code 128 + the signal; nothing is half written, as every docs section and result file is
    written whole (atomically)."""
    try:
        return main()
    except KeyboardInterrupt as e:  # monodiff9d's Interrupted is one, with the signal and what was saved
        print(f"{name}: {str(e) or 'interrupted'}; {kept}", file=sys.stderr)
        return getattr(e, "exit_code", 130)


def run_child(args: list[str], env: dict[str, str] | None = None) -> None:
    """``subprocess.run(args, check=True)``, except on Ctrl-C: the same signal reached the child (a ``monodiff9d``
    command, which stops its own workers and removes what it left half done), so wait for it to finish that.
    ``subprocess.run`` would SIGKILL it 0.25 s after the Ctrl-C, in the middle of its clean-up, and leave its
    worker processes orphaned."""
    proc = subprocess.Popen(args, env=env)
    try:
        rc = proc.wait()
    except KeyboardInterrupt:
        proc.wait()
        raise
    if rc:
        raise subprocess.CalledProcessError(rc, args)
