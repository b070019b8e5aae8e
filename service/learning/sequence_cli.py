"""`wrench train sequence`: seed 004's window estimator (MLP / SRN / LSTM / GRU / TCN) -> a `sequence` bundle.

Registered on the `wrench train` app by `register(app)`. Torch is imported inside the command; the bundle holds
the ONNX network only.
"""

from __future__ import annotations

import shlex
import sys
import time
from pathlib import Path
from typing import Annotated, Any

import typer

TRAIN_OFFSET, VAL_OFFSET, TEST_OFFSET = 0, 1, 2


def _command_line() -> str:
    argv = sys.argv[1:]
    if "sequence" in argv:
        argv = argv[argv.index("sequence") + 1:]
    return "wrench train sequence " + shlex.join(argv)


def register(app: typer.Typer) -> None:
    @app.command("sequence")
    def sequence(
        out: Annotated[Path, typer.Option("--out", help="bundle directory, e.g. models/continuum/sequence-1")],
        kind: Annotated[str, typer.Option(help="mlp, mlp-window, srn, lstm, gru or tcn")] = "gru",
        recording: Annotated[list[Path] | None, typer.Option("--recording", help="continuum recording(s) to "
                                                                                  "train on (repeatable; default: "
                                                                                  "simulate --seconds)")] = None,
        seconds: Annotated[float, typer.Option(help="seconds of the continuum scenario to simulate for "
                                                    "training")] = 600.0,
        val_seconds: Annotated[float, typer.Option(help="seconds of a separate validation recording (epoch "
                                                        "selection)")] = 60.0,
        test_seconds: Annotated[float, typer.Option(help="seconds of a separate test recording (reported in the "
                                                         "manifest's benchmarks)")] = 120.0,
        effects: Annotated[str, typer.Option(help="continuum effects spec ('' = realistic)")] = "",
        window: Annotated[int, typer.Option(help="samples per window (seed 004: 50 at 50 Hz)")] = 50,
        epochs: Annotated[int, typer.Option(help="epochs (seed 004: 100)")] = 30,
        stride: Annotated[int, typer.Option(help="each epoch uses every STRIDE-th window")] = 2,
        deltas: Annotated[bool, typer.Option(help="the network also sees the per-step increments")] = True,
        decoupled: Annotated[bool, typer.Option(help="seed 004's two half-width sub-estimators (x and y "
                                                     "tendons)")] = False,
        seed: Annotated[int, typer.Option(help="data seeds (train SEED, val SEED+1, test SEED+2) and the "
                                               "initialisation")] = 0,
        threads: Annotated[int, typer.Option(help="torch threads")] = 1,
        version: Annotated[str | None, typer.Option(help="bundle version (default: OUT's name)")] = None,
        overwrite: Annotated[bool, typer.Option(help="replace an existing bundle directory")] = False,
    ) -> None:
        """Seed 004's tip-force estimator on tendon displacements and tensions, exported to a `sequence` bundle."""
        from rich.console import Console

        console = Console()
        t_start = time.perf_counter()
        from service.learning.seq_nets import KINDS

        if kind not in KINDS:
            console.print(f"[red]error:[/red] --kind must be one of {', '.join(KINDS)}, got {kind!r}")
            raise typer.Exit(code=2)
        if out.exists() and not overwrite:
            console.print(f"[red]error:[/red] {out} exists; bundle versions are immutable (pass --overwrite)")
            raise typer.Exit(code=2)
        import numpy as np

        from service.bench.continuum import LABELS, force_metrics, sim_inputs, stream
        from service.bundles.manifest import sha256_file
        from service.bundles.write import provenance
        from service.estimators.sequence import SequenceEstimator, continuum_robot
        from service.learning import seq_nets as sn
        from service.learning import train_sequence as ts
        from service.recordings import load_recording

        data_notes: list[str] = []
        if recording:
            recs = [load_recording(p) for p in recording]
            data_notes += [f"recording {p} sha256={sha256_file(p)} ({r.n_samples} rows)" for p, r in
                           zip(recording, recs, strict=True)]
        else:
            with console.status(f"simulating {seconds:g} s of the continuum scenario..."):
                recs = [ts.simulate(seconds, seed + TRAIN_OFFSET, effects)]
            data_notes.append(f"wrench sim continuum --n {seconds:g} --seed {seed + TRAIN_OFFSET} --effects "
                              f"{effects!r} (= {recs[0].effects})")
        val_rec = ts.simulate(val_seconds, seed + VAL_OFFSET, effects)
        test_rec = ts.simulate(test_seconds, seed + TEST_OFFSET, effects)
        data_notes.append(f"validation: wrench sim continuum --n {val_seconds:g} --seed {seed + VAL_OFFSET}; test: "
                          f"--n {test_seconds:g} --seed {seed + TEST_OFFSET} (same effects)")
        train = ts.data_from_recordings(recs)
        val = ts.data_from_recordings([val_rec])
        cfg = sn.SeqNetConfig(kind, window=window, deltas=deltas,
                              hidden=(40, 50) if decoupled else (80, 100),
                              groups=sn.SEED004_GROUPS if decoupled else None,
                              tcn_channels=16 if decoupled else 32)
        tc = ts.TrainConfig(epochs=epochs, seed=seed, threads=threads, stride=1 if kind.startswith("mlp") else stride)

        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

        with Progress(TextColumn("{task.description:<10}"), BarColumn(), MofNCompleteColumn(),
                      TextColumn("{task.fields[info]}"), TimeElapsedColumn(), console=console) as pb:
            task = pb.add_task(kind, total=epochs, info="")

            def progress(epoch: int, total: int, m: dict[str, float]) -> None:
                pb.update(task, completed=epoch, info=f"loss {m['train_loss']:.4f}  val RMSE {m['val_rmse']:.4f} "
                                                      f"(best {m['best_val_rmse']:.4f})")

            model = ts.train_seq_model(cfg, train, val, tc, progress)
        onnx = sn.export_onnx(model.net)
        rows = np.linspace(0, len(val) - 1, 3).astype(int)
        windows = model.windows(val, rows)
        diff = {"batch1": sn.onnx_matches_torch(model.net, onnx, windows[:1]),
                "batch3": sn.onnx_matches_torch(model.net, onnx, windows)}
        if max(diff.values()) > sn.MAX_ABS_DIFF:
            console.print(f"[red]error:[/red] ONNX differs from torch by {max(diff.values()):.2e}")
            raise typer.Exit(code=1)
        sc = model.scaling
        est = SequenceEstimator(continuum_robot(), onnx, window=window, low=sc.x.low, high=sc.x.high,
                                out_mean=sc.y.mean, out_std=sc.y.std)
        test_in = sim_inputs(test_rec)
        pred, _ = stream(est, test_in)
        scored = np.arange(window - 1, test_rec.n_samples)
        test_metrics = force_metrics(pred[scored], np.asarray(test_rec.wrench)[scored, :2])
        half = test_rec.n_samples // 3
        sess = est.session()
        chunked = np.concatenate([sess.step(test_in.slice(slice(0, half))).wrench[:, :2],
                                  sess.step(test_in.slice(slice(half, None))).wrench[:, :2]])
        exact = bool(np.array_equal(chunked, pred))
        if not exact:
            console.print("[red]error:[/red] streaming in two chunks differs from the batch run")
            raise typer.Exit(code=1)
        assert model.train is not None
        bench: dict[str, Any] = {"test": test_metrics, "onnx_vs_torch": diff, "streaming_equals_batch": exact,
                                 "train": model.train.to_dict(), "flops": sn.count_flops(model.config),
                                 "n_parameters": sn.n_parameters(model.net)}
        command = _command_line()
        prov = provenance(command, data_notes, seed, notes="seed 004 window estimator; min-max scaling from the "
                          "training recordings; epoch with the lowest validation RMSE kept")
        robot = continuum_robot()
        label = f"{LABELS[kind]}{' decoupled' if decoupled else ''}"
        readme = (f"# continuum {label} tip-force estimator (seed 004)\n\n"
                  f"Window of {window} samples (50 Hz) of tendon_pos_1, tendon_pos_3, tendon_tension_1..4 -> tip "
                  f"force (f_x, f_y, N, frame `tip`). Kind `sequence`; runtime: numpy + ONNX Runtime. Trained by\n\n"
                  f"    {command}\n\nData: {'; '.join(data_notes)}.\n\nTest recording: RMSE F_x "
                  f"{test_metrics['rmse']['f_x']:.3f} N, F_y {test_metrics['rmse']['f_y']:.3f} N, |F_c| "
                  f"{test_metrics['rmse']['|F|']:.3f} N.\n\nLoading needs a robot: `load_bundle(dir, "
                  "robot=service.estimators.sequence.continuum_robot())` (the continuum twin is not a shipped "
                  "rigid robot).\n")
        path = ts.write_sequence_bundle(out, model=model, onnx_model=onnx, robot=robot,
                                        name=f"continuum {label} (seed 004)", version=version or out.name,
                                        provenance=prov, valid_ranges=ts.channel_ranges(recs),
                                        settings={"effects": effects or "@realistic"}, benchmarks=bench,
                                        readme=readme, overwrite=overwrite)
        m = test_metrics
        console.print(f"bundle: {path}  ({sum(f.stat().st_size for f in path.iterdir()) / 1e3:.0f} kB)")
        console.print(f"test RMSE / MAE (N): F_x {m['rmse']['f_x']:.3f} / {m['mae']['f_x']:.3f}, F_y "
                      f"{m['rmse']['f_y']:.3f} / {m['mae']['f_y']:.3f}, |F_c| {m['rmse']['|F|']:.3f} / "
                      f"{m['mae']['|F|']:.3f}; best epoch {model.train.best_epoch}/{model.train.epochs_run}; ONNX "
                      f"diff {max(diff.values()):.1e}; streaming == batch: {exact}")
        console.print(f"done in {(time.perf_counter() - t_start) / 60:.1f} min")
