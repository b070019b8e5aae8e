"""`wrench train tool-gravity`: identify a wrist-sensor tool (seed 003), calibrate the sensor and write a bundle.

    wrench train tool-gravity --robot lwr4 --out models/lwr4/tool-gravity-1 --seed 0

Without --recording the data come from the digital twin (`tool-gravity` scenario, `realistic` joint effects and
the sensor-side effects of `service.learning.train_tool.SensorSideEffects`); with --recording a user's recording
(ft_* columns, joint torques, x_phase or episode 0 = identification without contact, later episodes = hand
pushes for the calibration). The bundle holds the gravity network (ONNX) or the physical model alone
(--gravity-model physical), the physical model and the SVD calibration in its settings; it takes q and the raw
sensor reading ft and answers the interaction wrench at the flange, flange axes. Runtime: numpy, Pinocchio and
onnxruntime.
"""

from __future__ import annotations

import shlex
import sys
from pathlib import Path
from typing import Annotated, Any

import typer


def _command_line() -> str:
    argv = sys.argv[1:]
    if "tool-gravity" in argv:
        argv = argv[argv.index("tool-gravity") + 1:]
    return "wrench train tool-gravity " + shlex.join(argv)


def register(app: typer.Typer) -> None:
    """Add the `tool-gravity` command to the train app."""

    @app.command("tool-gravity")
    def tool_gravity(
        out: Annotated[Path, typer.Option("--out", help="bundle directory, e.g. models/lwr4/tool-gravity-1")],
        robot_id: Annotated[str, typer.Option("--robot", help="robot id or description path")] = "lwr4",
        recording: Annotated[Path | None, typer.Option(help="a recording with ft_* (default: the twin)")] = None,
        n: Annotated[int, typer.Option(help="twin: identification via orientations (2-4 s each)")] = 55,
        test_n: Annotated[int, typer.Option(help="twin: via orientations of the held-out test recording")] = 24,
        calibration_vias: Annotated[int, typer.Option(help="twin: calibration poses with hand pushes")] = 24,
        seed: Annotated[int, typer.Option(help="twin recording and network seeds")] = 0,
        effects: Annotated[str, typer.Option(help="twin joint effects")] = "@realistic",
        ideal_sensor: Annotated[bool, typer.Option(help="twin: no tilt, cable, noise or quantisation")] = False,
        gravity_model: Annotated[str, typer.Option(help="network or physical")] = "network",
        net: Annotated[str, typer.Option(help="seed 003 Table 2 label M1..M8 or KIND:W1,W2")] = "M2",
        representation: Annotated[str, typer.Option(help="orientation input: 6d, gravity or euler")] = "6d",
        restarts: Annotated[int, typer.Option(help="networks trained (seeds); the best validation one is kept")] = 5,
        stride: Annotated[int, typer.Option(help="use every k-th identification sample")] = 10,
        min_force: Annotated[float, typer.Option(help="calibration pairs need a compensated force above this, N")]
        = 2.0,
        contact_point: Annotated[str | None, typer.Option(help="where the hand pushes, flange frame, m: X,Y,Z "
                                                               "(default: the twin's hand point)")] = None,
        version: Annotated[str | None, typer.Option(help="bundle version (default: OUT's name)")] = None,
        overwrite: Annotated[bool, typer.Option(help="replace an existing bundle directory")] = False,
    ) -> None:
        """Seed 003: tool gravity (network or physical model) + SVD sensor calibration -> a tool-gravity bundle."""
        import numpy as np
        from rich.console import Console

        from service.bundles.manifest import sha256_file
        from service.bundles.write import provenance
        from service.errors import WrenchError
        from service.estimators.tool_gravity import fit_physical, rotation_angle_deg
        from service.learning.tool_nets import table2_config
        from service.learning.train_tool import (
            SensorSideEffects,
            block_split,
            calibrate,
            sensor_mount,
            set_threads,
            tool_data,
            tool_gravity_recording,
            train_tool_net,
            twin_contact_point,
            write_tool_bundle,
        )
        from service.recordings import load_recording
        from service.robots import get_robot
        from service.sim.effects import parse_effects
        from service.sim.scenarios.moving import ToolGravitySetup

        console = Console()
        set_threads()
        if gravity_model not in ("network", "physical"):
            console.print("[red]error:[/red] --gravity-model must be network or physical")
            raise typer.Exit(code=2)
        try:
            robot = get_robot(robot_id)
            sensor = SensorSideEffects.ideal() if ideal_sensor else SensorSideEffects()
            truth = None
            test_rec = None
            if recording is not None:
                rec = load_recording(recording, robot)  # the Robot: matched by identity, never re-resolved by id
                digest = sha256_file(recording)
                data_notes = [f"recording {recording} sha256={digest} ({rec.n_samples} rows)"]
            else:
                eff = parse_effects(effects, robot) if effects else []
                rec, truth = tool_gravity_recording(robot, n, seed, eff, sensor,
                                                    setup=ToolGravitySetup(calibration_vias=calibration_vias))
                test_rec, _ = tool_gravity_recording(robot, test_n, seed + 1, eff, sensor)
                data_notes = [f"wrench twin tool-gravity --robot {robot.id} --n {n} --seed {seed} (calibration_vias "
                              f"{calibration_vias}) --effects "
                              f"{effects}, sensor-side effects {'ideal' if ideal_sensor else 'default'} "
                              f"({rec.n_samples} rows); test: --n {test_n} --seed {seed + 1}"]
            D = tool_data(robot, rec)
        except WrenchError as exc:
            console.print(f"[red]error:[/red] {exc}")
            raise typer.Exit(code=2) from exc
        ident = D.subset(np.flatnonzero(D.phase < 0.5))
        if len(ident) < 20 or not np.any(D.phase > 0.5):
            console.print("[red]error:[/red] the recording needs identification rows (x_phase 0 / episode 0) and "
                          "calibration rows with hand pushes (x_phase 1 / later episodes)")
            raise typer.Exit(code=2)
        train = ident.subset(np.arange(0, len(ident), max(1, stride)))
        val = block_split(train.t, 0.15, 1.0, seed)
        physical = fit_physical(train.g_mount(), train.ft).params
        _, p_fs = sensor_mount(robot)
        trained = None
        onnx_diff = None
        if gravity_model == "network":
            X = train.features(representation)
            conf = table2_config(net, X.shape[1])
            with console.status(f"training {restarts} x {conf.label} on {len(train)} rows"):
                for r in range(max(1, restarts)):
                    cand = train_tool_net(conf, X, train.ft, seed=100 * seed + r, val_mask=val,
                                          representation=representation)
                    if trained is None or cand.val_loss < trained.val_loss:
                        trained = cand
            assert trained is not None
            import onnxruntime as ort

            sess = ort.InferenceSession(trained.onnx_bytes(), providers=["CPUExecutionProvider"])
            z = ((X - trained.x_mean) / trained.x_std).astype(np.float32)
            y = sess.run(None, {sess.get_inputs()[0].name: z})[0] * trained.y_std + trained.y_mean
            onnx_diff = float(np.max(np.abs(y - trained.predict(X))))
            tr_net = trained

            def gravity(d: Any) -> np.ndarray:
                return tr_net.predict(d.features(representation))
        else:
            def gravity(d: Any) -> np.ndarray:
                return physical.predict(d.R, d.gravity)
        cp = twin_contact_point(robot) if contact_point is None else np.array(
            [float(v) for v in contact_point.split(",")])
        try:
            run = calibrate(D, gravity, p_fs, robot=robot, reference="estimate", contact_point=cp,
                            min_force=min_force)
            cal, kab = run.calibration, run.kabsch
        except WrenchError as exc:
            console.print(f"[red]error:[/red] {exc}")
            raise typer.Exit(code=2) from exc
        bench: dict[str, Any] = {"contact_point_m": [float(v) for v in cp], "calibration_pairs": kab.n_pairs,
                                 "calibration_kabsch_rms_n": kab.rms, "reflection_corrected": kab.reflection_corrected,
                                 "training_rows": len(train)}
        if onnx_diff is not None:
            bench["onnx_max_abs_diff"] = onnx_diff
        if trained is not None:
            bench["network"] = {"label": trained.config.label, "seed": trained.seed, "val_loss": trained.val_loss,
                                "train_time_s": trained.train_time_s}
        if truth is not None:
            bench["rotation_error_deg"] = rotation_angle_deg(cal.rotation, truth.rotation)
            bench["physical_rotation_error_deg"] = rotation_angle_deg(physical.Q, truth.rotation)
        if test_rec is not None:
            T = tool_data(robot, test_rec)
            tid = T.subset(np.flatnonzero(T.phase < 0.5))
            tcal = T.subset(np.flatnonzero(T.phase > 0.5))

            def rmse(a: np.ndarray, b: np.ndarray) -> list[float]:
                return [float(v) for v in np.sqrt(np.mean((a - b) ** 2, axis=0))]

            bench["test_gravity_rmse"] = {"gravity_model": rmse(gravity(tid), tid.ft),
                                          "physical": rmse(physical.predict(tid.R, tid.gravity), tid.ft)}
            assert tcal.wrench is not None
            bench["test_interaction_rmse"] = rmse(cal.apply(tcal.ft - gravity(tcal)), tcal.wrench)
        valid = None
        if trained is not None:
            Xall = ident.features(representation)
            valid = (Xall.min(axis=0), Xall.max(axis=0))
        command = _command_line()
        prov = provenance(command, data_notes, seed,
                          notes=f"tool gravity: {gravity_model}"
                                + (f" {trained.config.label} on {representation}" if trained is not None else "")
                                + f"; SVD calibration against the robot's PFEM estimate ({kab.n_pairs} pairs)")
        readme = (f"# {robot.id} tool gravity bundle\n\nWritten by `{command}` (fixed seed {seed}).\n\n"
                  "Inputs: q (flange orientation by forward kinematics) and ft, the raw F/T reading in the sensor "
                  "frame. Output: the interaction wrench at the flange origin, flange axes: F_h = R (F_S - "
                  "F_gravity(orientation)) + t (seed 003 eq. 12), moments likewise, shifted from the sensor "
                  "origin. Gravity: "
                  + (f"{trained.config.label} network on the `{representation}` orientation features (ONNX)"
                     if trained is not None else "the physical model (settings.physical)")
                  + ". Data: " + "; ".join(data_notes) + "\n")
        name = f"{robot.id} tool gravity ({trained.config.label}, {representation})" if trained is not None else \
            f"{robot.id} tool gravity (physical model)"
        try:
            path = write_tool_bundle(out, robot, physical=physical, calibration=cal, provenance=prov,
                                     trained=trained, name=name, version=version, benchmarks=bench,
                                     feature_range=valid, readme=readme, overwrite=overwrite)
        except WrenchError as exc:
            console.print(f"[red]error:[/red] {exc}")
            raise typer.Exit(code=2) from exc
        console.print(f"wrote {path}")
        for key, value in bench.items():
            console.print(f"  {key}: {value}")


__all__ = ["register"]
