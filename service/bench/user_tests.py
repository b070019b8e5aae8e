"""A user's own recordings as extra test sets of a bench (`wrench bench ... --test REC`, repeatable).

Each bench scores its models on the files named with `--test`, with the metric of its built-in test sets, and
reports them in one table beside those sets. Nothing is picked up from a directory: only the files given. The files
are read and checked (robot, joint count, the channels the bench's metric needs) before any training starts, so a
wrong file fails in seconds with one line naming the fix.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from service.errors import WrenchError

if TYPE_CHECKING:
    from service.recordings import Recording

#: Column of the bench tables naming the test set; the built-in sets come first, then the user's files.
TEST_SET_COLUMN = "test set"


class TestRecordingError(WrenchError):
    """A recording given with --test that this bench cannot score; the message says what to change."""

    __test__ = False  # not a pytest test class

    def __init__(self, path: Path | str, problem: str):
        self.path = str(path)
        super().__init__(f"--test {path}: {problem}")


@dataclass(frozen=True)
class TestRecording:
    """One user recording to score: `label` (its file name) names it in the tables, unique within a run."""

    __test__ = False  # not a pytest test class

    label: str
    path: Path
    recording: Recording


def load_test_recordings(paths: Sequence[Path | str], *, bench: str, robots: Sequence[str] = (),
                         dof: int | None = None, needs: Sequence[str] = (),
                         needs_any: Sequence[Sequence[str]] = (),
                         validate_robot: bool = True) -> list[TestRecording]:
    """Read and check the --test recordings of `wrench bench <bench>`.

    robots: the robot ids the bench's models were trained for (empty: any); dof: the joint count they need; needs:
    Recording channels every file must carry (e.g. "wrench", "tau"); needs_any: groups of which each file must
    carry at least one (e.g. ("tau", "cur")). `validate_robot=False` for robots without a shipped description (the
    real-data arms, the real TDCR): the joint count is then the only robot check.
    """
    from service.recordings import load_recording

    out: list[TestRecording] = []
    seen: dict[str, int] = {}
    for raw in paths:
        path = Path(raw)
        if not path.is_file():
            raise TestRecordingError(path, "no such file (give a .parquet or .csv recording, e.g. one written by "
                                           "`wrench sim ... --out FILE`)")
        try:
            rec = load_recording(path, validate_robot=validate_robot)
        except WrenchError as err:
            raise TestRecordingError(path, str(err)) from None
        if robots and rec.robot not in robots:
            raise TestRecordingError(path, f"records robot {rec.robot!r}; `wrench bench {bench}` scores models of "
                                           f"{' or '.join(robots)}: give a recording of that robot")
        if dof is not None and rec.dof != dof:
            raise TestRecordingError(path, f"has {rec.dof} joints; the models of `wrench bench {bench}` take {dof}")
        missing = [c for c in needs if getattr(rec, c) is None]
        missing += [" or ".join(g) for g in needs_any if all(getattr(rec, c) is None for c in g)]
        if missing:
            raise TestRecordingError(path, f"has no {', '.join(missing)} columns; `wrench bench {bench}` scores its "
                                           "models against them")
        name = path.name
        seen[name] = seen.get(name, 0) + 1
        label = name if seen[name] == 1 else f"{name} ({seen[name]})"
        out.append(TestRecording(label, path, rec))
    return out


def cli_test_recordings(paths: Sequence[Path] | None, **kwargs: Any) -> list[TestRecording]:
    """`load_test_recordings` for a bench command: a bad file prints one line and exits with code 2."""
    if not paths:
        return []
    import typer

    try:
        return load_test_recordings(paths, **kwargs)
    except TestRecordingError as err:
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(code=2) from None


def markdown_test_sets(intro: str, columns: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """A markdown table of test sets (the built-in ones first, then the user's files) with `intro` above it."""
    lines = [intro, "", "| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def flagged_fraction(flags: np.ndarray, bit: int) -> float:
    """Fraction of samples whose flags carry `bit` (e.g. FLAG_OUT_OF_RANGE)."""
    return float(np.mean((np.asarray(flags) & bit) > 0)) if len(flags) else 0.0


def out_of_range_share(out: Any) -> float | None:
    """Fraction of an estimate's samples outside its model's training envelope; None for a model without one."""
    from service.estimators.base import FLAG_OUT_OF_RANGE

    if getattr(out, "out_of_range", None) is None:
        return None
    return flagged_fraction(out.flags, FLAG_OUT_OF_RANGE)


def share_cell(share: float | None) -> str:
    """'12%', or blank for a model without a training envelope."""
    return "" if share is None else f"{100 * share:.0f}%"


def out_of_range_channels(out: Any, top: int = 3) -> str:
    """The input channels an estimate most often finds outside the training envelope, 'q_3 41%, qd_2 7%'."""
    return channels_out(getattr(out, "out_of_range", None), getattr(out, "input_channels", ()), top)


def channels_out(mask: np.ndarray | None, names: Sequence[str], top: int = 3) -> str:
    """The `top` channels of a [N, C] out-of-range mask that are most often out, with their share of samples."""
    if mask is None or not len(names) or not mask.any():
        return ""
    share = mask.mean(axis=0)
    order = np.argsort(-share)[:top]
    return ", ".join(f"{names[i]} {100 * share[i]:.0f}%" if share[i] >= 0.005 else f"{names[i]} <1%"
                     for i in order if share[i] > 0)


def wrench_mae_entry(out: Any, truth: np.ndarray) -> dict[str, Any]:
    """Mean absolute error per wrench axis of an estimate against the true wrench [N, 6] (N, N·m).

    Also the share of samples outside the training envelope and the channels that leave it most often.
    """
    mae = np.mean(np.abs(np.asarray(out.wrench) - truth), axis=0)
    return {"samples": int(truth.shape[0]), "mae": mae.tolist(), "force_mae": float(mae[:3].mean()),
            "moment_mae": float(mae[3:].mean()), "out_of_range": out_of_range_share(out),
            "out_of_range_channels": out_of_range_channels(out)}


#: Columns of `wrench_mae_rows`.
WRENCH_MAE_COLUMNS = (TEST_SET_COLUMN, "model", "samples", "force MAE N", "moment MAE N·m", "out of range",
                      "channels out")


def wrench_mae_rows(test_sets: dict[str, dict[str, dict[str, Any]]]) -> list[list[str]]:
    """Table rows of {test set: {model: wrench_mae_entry}} in order."""
    return [[set_name, model, str(e["samples"]), f"{e['force_mae']:.2f}", f"{e['moment_mae']:.2f}",
             share_cell(e["out_of_range"]), e["out_of_range_channels"]]
            for set_name, models in test_sets.items() for model, e in models.items()]


__all__ = ["TEST_SET_COLUMN", "WRENCH_MAE_COLUMNS", "TestRecording", "TestRecordingError", "channels_out",
           "cli_test_recordings", "flagged_fraction", "load_test_recordings", "markdown_test_sets",
           "out_of_range_channels", "out_of_range_share", "share_cell", "wrench_mae_entry",
           "wrench_mae_rows"]
