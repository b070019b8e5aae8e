"""Write one benchmark's section of benchmarks/RESULTS.md, replacing the previous run of the same benchmark."""

from __future__ import annotations

import datetime as _dt
import os
import platform
import re
import sys
from pathlib import Path

RESULTS = Path(__file__).parent / "RESULTS.md"
HEADER = (
    "# Benchmark results\n\nEach section is rewritten by the command named in it; "
    "numbers are from the machine named.\n"
)


def machine() -> str:
    return f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"


def write_section(key: str, title: str, command: str, body: str) -> None:
    """Replace (or append) the section `key` of RESULTS.md with `body` (markdown)."""
    text = RESULTS.read_text() if RESULTS.exists() else HEADER
    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    section = (f"<!-- {key} -->\n## {title}\n\nCommand: `{command}`  \nRun: {stamp} on {machine()}\n\n"
               f"{body.strip()}\n<!-- /{key} -->\n")
    pattern = re.compile(rf"<!-- {re.escape(key)} -->.*?<!-- /{re.escape(key)} -->\n", re.S)
    text = pattern.sub(lambda _m: section, text) if pattern.search(text) else text.rstrip() + "\n\n" + section
    RESULTS.write_text(text)


def command_line() -> str:
    """The command as it runs from the repository root: the venv's interpreter (bare `python` lacks `service`)."""
    root = Path(__file__).resolve().parent.parent
    exe = Path(sys.executable)
    try:
        python = exe.relative_to(root).as_posix() if exe.is_relative_to(root) else ".venv/bin/python"
    except ValueError:
        python = ".venv/bin/python"
    script = Path(sys.argv[0]).resolve()
    script_text = script.relative_to(root).as_posix() if script.is_relative_to(root) else Path(sys.argv[0]).as_posix()
    return " ".join([python, script_text, *sys.argv[1:]])
