"""`wrench loadtest` prints a table that fits 100 columns, headers whole, even with 7-digit values."""

from __future__ import annotations

import dataclasses
import io

from rich.console import Console
from rich.table import Table

from clients.loadtest import CONSOLE_COLUMNS, RunResult, console_rows


def _worst_case() -> RunResult:
    kw = {}
    for f in dataclasses.fields(RunResult):
        t = str(f.type)
        kw[f.name] = (9_999_999.0 if "float" in t else 9_999_999 if "int" in t else False if "bool" in t
                      else [] if "list" in t else "x")
    kw.update(sessions=1024, answered=9_999_998, expected=9_999_999, rtt_us=None, server_cpu_pct=100.0)
    return RunResult(**kw)


def test_console_table_fits_100_columns_with_whole_headers():
    rows, notes = console_rows([_worst_case()])
    table = Table(box=None, pad_edge=False, header_style="bold")  # as clients/cli.py builds it
    for col in CONSOLE_COLUMNS:
        table.add_column(col, justify="right", no_wrap=True)
    for row in rows:
        table.add_row(*row)
    buf = io.StringIO()
    Console(file=buf, width=100, color_system=None).print(table)
    lines = [line.rstrip() for line in buf.getvalue().splitlines() if line.strip()]
    assert max(len(line) for line in lines) <= 100
    assert lines[0].split() == " ".join(CONSOLE_COLUMNS).split()  # no header cut or wrapped
    assert "µs" in lines[0] and "us " not in lines[0]
    assert notes and "p99.9" in notes[0] and "9,999,998 / 9,999,999 answered" in notes[0]


def test_numbers_for_people():
    from service.numbers import number, quantity

    assert quantity(8.891e-15, "N") == "0 N" and quantity(-3e-12, "N·m") == "0 N·m"
    assert quantity(0.01234567, "N") == "0.01235 N" and number(float("nan")) == "n/a"
    assert number(float("inf")) == "inf" and number(12345.6) == "1.235e+04"
