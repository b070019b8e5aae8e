"""Record a benchmark's section of benchmarks/RESULTS.md from the `wrench bench ...` commands.

The writer itself (`benchmarks/results.py: write_section`) lives beside the benchmark scripts, outside the package,
so it is loaded by path: recording works from a source checkout.
"""

from __future__ import annotations

import importlib.util
import shlex
import sys
from pathlib import Path

RESULTS_WRITER = Path(__file__).resolve().parent.parent.parent / "benchmarks" / "results.py"


def write_results_section(key: str, title: str, body: str, command: str | None = None) -> None:
    """Replace (or append) section `key` of benchmarks/RESULTS.md; `command` defaults to the command line as typed."""
    spec = importlib.util.spec_from_file_location("wrench_benchmark_results", RESULTS_WRITER)
    if spec is None or spec.loader is None or not RESULTS_WRITER.is_file():
        raise FileNotFoundError(f"{RESULTS_WRITER} not found: recording results works from a source checkout")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    mod.write_section(key, title, command or "wrench " + shlex.join(sys.argv[1:]), body)
