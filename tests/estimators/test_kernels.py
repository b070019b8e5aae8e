"""The single-sample fast path (compiled kernels, one shared flange SVD, native contact answer) equals the numpy
reference path: every shipped iiwa7 bundle, random poses and near-singular ones."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from service.bundles.load import load_bundle
from service.estimators import kernels
from service.estimators.base import FLAG_NEAR_SINGULAR, FLAG_OUT_OF_RANGE, JointInputs
from service.estimators.contact import ContactSpec, FlangeSVD

MODELS = Path(__file__).resolve().parents[2] / "models" / "iiwa7"
BUNDLES = ("pfem-1", "dls-1", "static-dnn-1", "static-dnn-2", "static-dnn-sim-1")


def _reference(bundle):
    """The bundle's estimator and contact solver with the compiled kernels off: the numpy reference."""
    est = bundle.estimator
    static = getattr(est, "static", est)
    static.solver._kernels = None
    solver = bundle.contact.solver(ContactSpec())
    solver._kernels = None
    return est, solver


def _poses(robot, n: int, seed: int, near_singular: bool) -> np.ndarray:
    rng = np.random.default_rng(seed)
    q = robot.random_configurations(n, rng, margin=0.1)
    if near_singular:  # the arm stretched out (q2, q4, q6 ~ 0) or a wrist singularity (q6 ~ 0), some exactly
        q[:, [1, 3, 5]] = rng.normal(scale=1e-3, size=(n, 3)) * (rng.uniform(size=(n, 1)) > 0.2)
        q[: n // 4, 5] = 0.0
        q[n // 4: n // 2, [1, 3, 5]] = 0.0
    return q


def _inputs(robot, q: np.ndarray, seed: int) -> list[JointInputs]:
    rng = np.random.default_rng(seed)
    n = q.shape[0]
    qd = rng.normal(scale=0.3, size=q.shape)
    tau = rng.normal(scale=5.0, size=q.shape)
    g = np.array([[0.0, 0.0, -9.80665]])
    return [JointInputs(q=q[i:i + 1], qd=qd[i:i + 1], tau=tau[i:i + 1], gravity=g, t=np.array([i * 1e-3]))
            for i in range(n)]


def _close(a, b, rtol, what):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    assert np.array_equal(np.isnan(a), np.isnan(b)), what
    scale = np.nanmax(np.abs(b)) if np.isfinite(b).any() else 1.0
    np.testing.assert_allclose(a, b, rtol=rtol, atol=rtol * scale, equal_nan=True, err_msg=what)


def test_kernels_are_compiled_here():
    """numba is a serve dependency: the fast path below runs the compiled kernels, not the fallback."""
    assert kernels.get() is not None


@pytest.mark.parametrize("near_singular", [False, True])
@pytest.mark.parametrize("version", BUNDLES)
def test_fast_path_equals_the_numpy_reference(version, near_singular):
    fast_bundle = load_bundle(MODELS / version)
    ref_bundle = load_bundle(MODELS / version)
    est = fast_bundle.estimator
    ref, ref_contact = _reference(ref_bundle)
    contact = fast_bundle.contact.solver(ContactSpec())
    assert contact.native_frame == "flange" and contact._kernels is not None
    robot = fast_bundle.robot
    q = _poses(robot, 40, 7, near_singular)
    inputs = _inputs(robot, q, 8)
    session, ref_session = est.session(), ref.session()
    fast = [session.step(x) for x in inputs]  # the stream's case: one sample per step
    # The reference: the numpy path on the whole sequence at once (batch rows: einsum, near_singular, no SVD reuse).
    batch = JointInputs(**{f: None if getattr(inputs[0], f) is None else np.concatenate([getattr(x, f) for x in inputs])
                           for f in JointInputs.__dataclass_fields__})
    want = ref_session.step(batch)
    learned = fast_bundle.manifest.kind == "static-dnn"
    for name in ("singular_values", "weak_directions", "tau_ext", "dynamics_ignored", "out_of_range"):
        got = [getattr(a, name) for a in fast]
        if got[0] is None:
            assert getattr(want, name) is None, name
            continue
        assert np.array_equal(np.concatenate(got), getattr(want, name)), name  # the same SVD and physics, bit for bit
    # the network rounds differently by batch size (onnxruntime's float32 kernels); the solve to rounding
    _close(np.concatenate([a.wrench for a in fast]), want.wrench, 1e-5 if learned else 1e-12, "wrench")
    _close(np.concatenate([a.sigma for a in fast]), want.sigma, 1e-12, "sigma")
    assert np.array_equal(np.concatenate([a.flags for a in fast]), want.flags), "flags"
    if near_singular:
        assert (want.flags & FLAG_NEAR_SINGULAR).any()  # the poses do reach the near-singular flag
    if learned:  # and the envelope's flag and widened intervals are exercised
        assert (want.flags & FLAG_OUT_OF_RANGE).any()
    for i, a in enumerate(fast):
        assert isinstance(a.flange_svd, FlangeSVD)
        got = contact.answer(a, inputs[i].q)  # from the estimate's own Jacobian SVD, compiled arithmetic
        row = dataclasses.replace(a, flange_svd=None)
        expect = ref_contact.answer(row, inputs[i].q)  # its own Jacobian and SVD, numpy
        for name in ("observable", "rank", "near_singular"):
            assert np.array_equal(getattr(got, name), getattr(expect, name)), (i, name)
        # The two Jacobians (the estimator's in flange axes, the contact point's turned into them) agree to
        # rounding, which the solve amplifies by the condition number s_max / s_min of the seen directions.
        sv = a.flange_svd.s_list[: int(got.rank[0])]
        rtol = max(1e-10, 1e-13 * sv[0] / sv[-1])
        for name in ("values", "noise_gain", "weakest_gain", "sigma"):
            _close(getattr(got, name), getattr(expect, name), rtol, f"sample {i} {name}")
        obs_got, obs_want = got.observability(0), expect.observability(0)
        assert obs_got["rank"] == obs_want["rank"] and obs_got["unobservable"] == obs_want["unobservable"]
        weakest, weakest_want = np.asarray(obs_got["weakest_direction"]), np.asarray(obs_want["weakest_direction"])
        if near_singular and float(weakest @ weakest_want) < 0:
            # A direction is a line: at poses with exact zeros in J (q2 = q4 = q6 = 0) the two Jacobians' last-bit
            # differences may flip LAPACK's choice of sign; the line is the same.
            weakest = -weakest
        _close(weakest, weakest_want, rtol, f"sample {i} weakest direction")
    if near_singular:
        assert any(not c.observable.all() for c in (contact.answer(a, x.q) for a, x in zip(fast, inputs,
                                                                                             strict=True)))


def test_contact_kernel_equals_numpy_on_other_specs():
    """Specs that are not the estimator's output (a force at the tool, a wrench in base axes) take the contact
    stage's own Jacobian: compiled and numpy arithmetic agree there too."""
    bundle = load_bundle(MODELS / "pfem-1")
    robot = bundle.robot
    q = _poses(robot, 30, 9, near_singular=True)
    tau = np.random.default_rng(10).normal(scale=5.0, size=q.shape)
    for spec in (ContactSpec(model="force", point="tool", axes="base"), ContactSpec(axes="base"),
                 ContactSpec(offset_m=(0.0, 0.0, 0.1))):
        fast = bundle.contact.solver(spec)
        from service.estimators.contact import ContactSolver

        ref = ContactSolver(robot, spec, damping_m=fast.damping2**0.5, compiled=False)
        for i in range(q.shape[0]):
            a, b = fast.solve(q[i:i + 1], tau[i:i + 1]), ref.solve(q[i:i + 1], tau[i:i + 1])
            assert np.array_equal(a.observable, b.observable) and np.array_equal(a.rank, b.rank)
            assert np.array_equal(a.near_singular, b.near_singular)
            for name in ("values", "noise_gain", "weakest", "weakest_gain"):
                _close(getattr(a, name), getattr(b, name), 1e-12, f"{spec} sample {i} {name}")
