"""The `sequence` estimator (seed 004): streaming == batch exactly, warm-up, q unused, bundles, path dependence."""

import json

import numpy as np
import pytest

from service.errors import NonFiniteInput
from service.estimators.base import FLAG_OUT_OF_RANGE, FLAG_WARMING_UP, JointInputs, MissingInput
from service.estimators.sequence import SEED004_INPUTS, SequenceEstimator, continuum_robot
from service.sim.continuum import CONTINUUM_ROBOT
from service.sim.scenarios.continuum import generate

WINDOW = 10


@pytest.fixture(scope="module")
def recording():
    return generate(None, 12, 5, "")


@pytest.fixture(scope="module")
def trained(recording):
    """A small GRU (random weights are enough for the pipeline checks) with the recording's min-max scaling."""
    pytest.importorskip("torch")
    from service.learning.seq_nets import SeqNetConfig, build_seq_net, export_onnx
    from service.learning.train_sequence import Scaling, SeqModel, data_from_recordings

    data = data_from_recordings([recording])
    scaling = Scaling.fit(data)
    cfg = SeqNetConfig("gru", window=WINDOW, hidden=(12, 16), deltas=True, delta_scale=scaling.delta_scale)
    model = SeqModel(build_seq_net(cfg, seed=0), cfg, scaling)
    return model, export_onnx(model.net)


def _estimator(trained):
    model, onnx = trained
    sc = model.scaling
    return SequenceEstimator(CONTINUUM_ROBOT, onnx, window=WINDOW, low=sc.x.low, high=sc.x.high,
                             out_mean=sc.y.mean, out_std=sc.y.std)


def _inputs(rec, rows=slice(None), q=None):
    tp, tt = rec.tendon_pos[rows], rec.tendon_tension[rows]
    q = np.zeros((len(tp), 2)) if q is None else q
    return JointInputs.build(CONTINUUM_ROBOT, q, tendon_pos=tp, tendon_tension=tt)


def test_streaming_equals_batch_exactly(trained, recording):
    est = _estimator(trained)
    inputs = _inputs(recording)
    batch = est.estimate(inputs)
    assert batch.wrench.shape == (recording.n_samples, 6) and batch.frame == "tip"
    assert np.all(batch.wrench[:, 2:] == 0) and np.all(np.isfinite(batch.wrench))
    sess = est.session()
    parts, start = [], 0
    for size in (1, 1, 3, 7, 50, 1, 200):
        parts.append(sess.step(inputs.slice(slice(start, start + size))))
        start += size
    parts.append(sess.step(inputs.slice(slice(start, None))))
    streamed = parts[0].concat(parts)
    assert np.array_equal(streamed.wrench, batch.wrench)  # bit for bit
    assert np.array_equal(streamed.flags, batch.flags)
    assert np.array_equal(est.estimate(inputs).wrench, batch.wrench)  # each batch call is a fresh session


def test_runtime_matches_torch_on_the_same_windows(trained, recording):
    from service.learning.train_sequence import data_from_recordings

    model, _ = trained
    data = data_from_recordings([recording])
    torch_pred = model.predict(data)
    onnx_pred = _estimator(trained).estimate(_inputs(recording)).wrench[:, :2]
    assert np.max(np.abs(onnx_pred - torch_pred)) < 1e-4 * np.max(model.scaling.y.std)


def test_warm_up_is_flagged_and_padded_with_the_first_sample(trained, recording):
    est = _estimator(trained)
    out = est.estimate(_inputs(recording, slice(0, 3 * WINDOW)))
    warm = (out.flags & FLAG_WARMING_UP) > 0
    assert warm[:WINDOW - 1].all() and not warm[WINDOW - 1:].any()
    first = est.scale(est.features(_inputs(recording, slice(0, 1)))).astype(np.float32)
    padded = np.repeat(first[None], WINDOW, axis=1)  # the window before the session has history
    y0 = est.run_window(padded) * est.out_std + est.out_mean
    assert np.array_equal(out.wrench[0, :2], y0)
    sess = est.session()
    sess.step(_inputs(recording, slice(0, 2 * WINDOW)))
    sess.reset()  # forgets the window: warming up again
    again = sess.step(_inputs(recording, slice(0, 2 * WINDOW)))
    assert np.array_equal(again.wrench, out.wrench[:2 * WINDOW]) and np.array_equal(again.flags,
                                                                                      out.flags[:2 * WINDOW])


def test_q_is_never_read_and_inputs_are_checked(trained, recording):
    est = _estimator(trained)
    rows = slice(0, 40)
    a = est.estimate(_inputs(recording, rows))
    b = est.estimate(_inputs(recording, rows, q=np.random.default_rng(0).normal(size=(40, 2))))
    assert np.array_equal(a.wrench, b.wrench)
    with pytest.raises(MissingInput):
        est.estimate(JointInputs.build(CONTINUUM_ROBOT, np.zeros((3, 2)), tendon_pos=recording.tendon_pos[:3]))
    bad = np.array(recording.tendon_tension[:3])
    bad[1, 2] = np.nan
    with pytest.raises(NonFiniteInput):
        est.estimate(JointInputs.build(CONTINUUM_ROBOT, np.zeros((3, 2)), tendon_pos=recording.tendon_pos[:3],
                                       tendon_tension=bad))
    far = np.array(recording.tendon_tension[:3]) + 1000.0
    out = est.estimate(JointInputs.build(CONTINUUM_ROBOT, np.zeros((3, 2)), tendon_pos=recording.tendon_pos[:3],
                                         tendon_tension=far))
    assert np.all(out.flags & FLAG_OUT_OF_RANGE)


def test_from_manifest_round_trip(trained, recording, tmp_path):
    from service.bundles.load import verify_bundle
    from service.bundles.manifest import Manifest
    from service.bundles.write import provenance
    from service.estimators.factory import estimator_from_manifest
    from service.learning.train_sequence import channel_ranges, write_sequence_bundle

    model, onnx = trained
    robot = continuum_robot()
    path = write_sequence_bundle(tmp_path / "sequence-test", model=model, onnx_model=onnx, robot=robot,
                                 name="test GRU", version="sequence-test",
                                 provenance=provenance("pytest", ["continuum 12 s seed 5"], 0, commit="test"),
                                 valid_ranges=channel_ranges([recording]))
    manifest = Manifest.model_validate_json((path / "manifest.json").read_text())
    assert manifest.kind == "sequence" and manifest.output_frame == "tip" and manifest.robot.id == "continuum"
    assert manifest.settings["window"] == WINDOW
    assert [tuple(p) for p in manifest.settings["inputs"]] == list(SEED004_INPUTS)
    est = estimator_from_manifest(robot, manifest, path)
    inputs = _inputs(recording)
    assert np.array_equal(est.estimate(inputs).wrench, _estimator(trained).estimate(inputs).wrench)
    checks = {c.name: c for c in verify_bundle(path, robot=robot)}
    assert all(c.ok for n, c in checks.items() if n != "dry run"), [c for c in checks.values() if not c.ok]
    assert json.loads((path / "manifest.json").read_text())["networks"][0]["input_shape"][1:] == [WINDOW, 6]


def test_turning_points_and_reversal_mask():
    from service.bench.continuum import reversal_mask, samples_since, turning_points

    s = np.concatenate([np.linspace(0, 1, 11), np.linspace(1, 0.2, 9)[1:], np.linspace(0.2, 0.25, 5)[1:]])
    assert turning_points(s, 0.1).tolist() == [10]  # the rise back of 0.05 at the end is below the threshold
    assert samples_since(np.array([2, 5]), 8).tolist()[2:] == [0, 1, 2, 0, 1, 2]
    mask = reversal_mask(np.stack([s, s], axis=1), threshold_n=0.1, after=3)
    assert np.flatnonzero(mask).tolist() == [10, 11, 12]


# --- why a window: the loading path (seed 004 Fig. 2) ---------------------------------------------------------------

@pytest.fixture(scope="module")
def stand_ins():
    """Ridge stand-ins (memoryless, 10-sample history) on the realistic twin with and without tendon friction."""
    from service.bench.continuum import stand_in_path_dependence

    return {"on": stand_in_path_dependence(""), "off": stand_in_path_dependence("@realistic,friction(mu=0)")}


def test_memoryless_error_follows_the_loading_path_branch_only_with_friction(stand_ins):
    """Seed 004's reason: with tendon-sheath friction the same tendon readings belong to different forces on the
    loading and unloading branches (its Fig. 2), so a memoryless estimator's error flips sign where the loading
    path reverses: along every tendon it under-reads on the rising-tension branch and over-reads on the falling
    one, and a 10-sample history removes a good part of the error. Without friction the branch does not matter
    and history adds nothing. Stand-ins: ridge regressions on quadratic features (the bench trains the networks).
    On this twin the memoryless error is not larger in magnitude near the reversals (the bench reports that
    split, `reversal_memoryless` here)."""
    on, off = stand_ins["on"], stand_ins["off"]
    assert np.all(np.array(on["branch_split_memoryless"]) > 0.03), on  # N, each of the 4 tendons
    assert np.all(np.abs(off["branch_split_memoryless"]) < 0.015), off
    assert np.all(np.abs(on["branch_split_history"]) < 0.5 * np.array(on["branch_split_memoryless"])), on
    assert on["rmse_history"] < 0.8 * on["rmse_memoryless"] and on["rmse_memoryless"] > 2.0 * off["rmse_memoryless"]
    assert off["rmse_history"] > 0.9 * off["rmse_memoryless"]


def test_memoryless_error_stays_after_the_load_returns_to_zero_only_with_friction(stand_ins):
    """Seed 004's example of the reason (its Fig. 2b and §Results): when the contact force returns to zero the
    tendon-sheath friction keeps the tensions where the load left them (the band F_f), so a memoryless estimator
    reads a force that is not there. On the twin (ground-truth contact flag): in the first 0.5 s after the contact
    is released, and in free motion later, its error is several times the frictionless twin's, where free
    motion is read almost exactly; a 10-sample history takes a good part of it away, and adds nothing without
    friction. (The error does not decay within 0.5 s of the release: the tendons stay on their branch until they
    slide again.)"""
    on, off = stand_ins["on"], stand_ins["off"]
    mem_on, mem_off = on["phases_memoryless"]["phases"], off["phases_memoryless"]["phases"]
    hist_on, hist_off = on["phases_history"]["phases"], off["phases_history"]["phases"]
    assert on["phases_memoryless"]["phase_fraction"]["release"] > 0.03  # the recording has releases
    for phase in ("release", "free"):  # N, force-vector RMSE; the true force is zero in both
        assert mem_on[phase] > 5.0 * mem_off[phase], (phase, mem_on, mem_off)
        assert hist_on[phase] < 0.8 * mem_on[phase], (phase, hist_on, mem_on)
        assert hist_off[phase] > 0.9 * mem_off[phase], (phase, hist_off, mem_off)
    # In contact the friction adds less, relative to what the frictionless twin already misses there.
    assert mem_on["contact"] / mem_off["contact"] < 0.5 * mem_on["free"] / mem_off["free"], (mem_on, mem_off)


def test_bundle_session_through_the_loader_equals_the_offline_batch(trained, recording, tmp_path):
    """Issue 10 item 5: a streaming session of the loaded bundle answers what the offline batch run answers."""
    from service.bundles.load import load_bundle
    from service.bundles.write import provenance
    from service.learning.train_sequence import channel_ranges, write_sequence_bundle

    model, onnx = trained
    robot = continuum_robot()
    path = write_sequence_bundle(tmp_path / "sequence-test", model=model, onnx_model=onnx, robot=robot,
                                 name="test GRU", version="sequence-test",
                                 provenance=provenance("pytest", ["continuum 12 s seed 5"], 0, commit="test"),
                                 valid_ranges=channel_ranges([recording]))
    bundle = load_bundle(path, robot=robot)  # the dry run feeds tendon channels (the middle of valid_ranges)
    assert bundle.robot.id == "continuum" and bundle.kind == "sequence"
    assert load_bundle(path).robot.fingerprint() == robot.fingerprint()  # no robot given: resolved by id
    inputs = _inputs(recording)
    offline = bundle.estimate(inputs)
    sess = bundle.session()
    cut = [0, 1, 17, 200, recording.n_samples]
    streamed = offline.concat([sess.step(inputs.slice(slice(a, b))) for a, b in zip(cut[:-1], cut[1:], strict=True)])
    assert np.array_equal(streamed.wrench, offline.wrench) and np.array_equal(streamed.flags, offline.flags)
