"""Per-channel training envelope: the mask names the channel that leaves it, sigma widens by the stated rule outside
and is unchanged inside, FLAG_OUT_OF_RANGE is the OR of the mask (static-dnn, residual, sequence, tool-gravity)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from service.estimators.base import FLAG_OUT_OF_RANGE, JointInputs
from service.estimators.envelope import SIGMA_GROWTH, InputEnvelope, widen_sigma

MODELS = Path(__file__).resolve().parents[2] / "models"


def _bundle(robot: str, version: str):  # type: ignore[no-untyped-def]
    from service.bundles.load import load_bundle

    path = MODELS / robot / version
    if not (path / "manifest.json").exists():
        pytest.skip(f"shipped bundle {robot}/{version} absent")
    return load_bundle(path).estimator


def _flag_is_or_of_mask(out) -> None:  # type: ignore[no-untyped-def]
    assert out.out_of_range is not None and out.out_of_range.shape == (out.n_samples, len(out.input_channels))
    assert np.array_equal((out.flags & FLAG_OUT_OF_RANGE) > 0, out.out_of_range.any(axis=1))


def _named(out) -> list[list[str]]:  # type: ignore[no-untyped-def]
    return [[c for c, bad in zip(out.input_channels, row, strict=True) if bad] for row in out.out_of_range]


# --- the envelope itself ---------------------------------------------------------------------------------------------

def test_envelope_mask_distance_and_tolerance():
    env = InputEnvelope(("a", "b", "c"), np.array([0.0, -1.0, 2.0]), np.array([1.0, 1.0, 2.0]), tolerance=0.1)
    x = np.array([[0.5, 0.0, 2.0],     # inside
                  [1.1, 0.0, 2.0],     # a exactly on the tolerance band's edge: inside
                  [1.2, 0.0, 2.0],     # a 0.1 beyond the band (span 1): d = 0.1
                  [0.5, -1.6, 2.0],    # b 0.4 below the band (span 2): d = 0.2
                  [0.5, 0.0, 2.3]])    # c constant in training (span 1 unit): band 2 +- 0.1, d = 0.2
    mask, d = env.check(x)
    assert mask.tolist() == [[False] * 3, [False] * 3, [True, False, False], [False, True, False],
                             [False, False, True]]
    assert d is not None
    assert np.allclose(d, [0.0, 0.0, 0.1, 0.2, 0.2])
    inside_mask, inside_d = env.check(x[:2])
    assert not inside_mask.any() and inside_d is None
    sigma = np.ones((5, 6))
    assert np.allclose(widen_sigma(sigma, d), (1 + SIGMA_GROWTH * d)[:, None])
    inside_sigma = sigma[:2]
    assert widen_sigma(inside_sigma, inside_d) is inside_sigma


def test_envelope_refuses_inverted_bounds():
    with pytest.raises(ValueError, match="b has max < min"):
        InputEnvelope(("a", "b"), np.array([0.0, 1.0]), np.array([1.0, 0.0]))


# --- static-dnn (iiwa7, calibrated intervals) -------------------------------------------------------------------------

def _static_inputs(est, q: np.ndarray) -> JointInputs:  # type: ignore[no-untyped-def]
    """Inputs at poses q whose measured torque is the gravity model's: tau_delta = 0 (inside its envelope)."""
    robot = est.robot
    zero = JointInputs.build(robot, q, tau=np.zeros_like(q))
    _X, tau_delta, _frames, _J = est.features(zero)
    return JointInputs.build(robot, q, tau=-tau_delta)


def test_static_dnn_names_the_joint_and_widens_sigma_monotonically():
    est = _bundle("iiwa7", "static-dnn-1")
    lo, hi = est.valid_ranges["q"]
    q_mid = 0.5 * (lo + hi)
    span3 = hi[2] - lo[2]
    beyond = np.array([0.0, 0.02, 0.05, 0.1, 0.2])  # q_3 this many training spans above its max (0: on it)
    q = np.repeat(q_mid[None], 1 + beyond.size, axis=0)
    q[1:, 2] = hi[2] + beyond * span3
    inp = _static_inputs(est, q)
    out = est.estimate(inp)
    _flag_is_or_of_mask(out)
    assert out.input_channels[:7] == tuple(f"q_{k}" for k in range(1, 8))
    assert "tau_delta_1" in out.input_channels and out.input_channels[-3:] == ("fap_x", "fap_y", "fap_z")
    names = _named(out)
    assert names[0] == [] and names[1] == []  # the mid pose and the pose on the recorded max are inside
    assert all(n == ["q_3"] for n in names[2:])
    # Unwidened calibrated half-widths at the same poses (the pinv row norms of this Jacobian).
    _X, _td, _fr, J = est.features(inp)
    calibrated = est.solver.observe(J)[3]
    assert np.array_equal(out.sigma[:2], calibrated[:2])  # inside: exactly the calibrated intervals
    ratio = out.sigma / calibrated
    assert np.allclose(ratio, ratio[:, :1])  # one factor per sample, every axis
    assert np.allclose(ratio[:, 0], np.concatenate([[1.0], 1 + SIGMA_GROWTH * beyond]), rtol=1e-9)
    assert np.all(np.diff(ratio[:, 0]) >= 0) and np.all(np.diff(ratio[1:, 0]) > 0)


def test_static_dnn_single_sample_path_gives_the_batch_mask():
    est = _bundle("iiwa7", "static-dnn-1")
    lo, hi = est.valid_ranges["q"]
    q = np.repeat((0.5 * (lo + hi))[None], 3, axis=0)
    q[1, 5] = lo[5] - 0.1  # q_6 below its training minimum
    inp = _static_inputs(est, q)
    tau = inp.tau.copy()
    tau[2, 0] += 10 * (est.valid_ranges["tau_delta"][1][0] - est.valid_ranges["tau_delta"][0][0])
    inp = JointInputs.build(est.robot, q, tau=tau)
    batch = est.estimate(inp)
    assert _named(batch) == [[], ["q_6"], ["tau_delta_1"]]
    for i in range(3):
        one = est.estimate(inp.slice(slice(i, i + 1)))
        assert np.array_equal(one.out_of_range, batch.out_of_range[i:i + 1])
        assert np.array_equal(one.sigma, batch.sigma[i:i + 1])
        assert one.flags[0] == batch.flags[i]


# --- residual (heavy6 CNN-GRU, streaming) --------------------------------------------------------------------------

def test_residual_names_the_velocity_channel_and_streams_like_the_batch():
    est = _bundle("heavy6", "residual-1")
    env = est.predictor.envelope
    assert env.channels[:6] == tuple(f"q_{k}" for k in range(1, 7)) and env.channels[-1] == "load_mass"
    mid = 0.5 * (env.low + env.high)
    x = np.repeat(mid[None], 4, axis=0)
    span = env.high - env.low
    x[2, 6 + 1] = env.high[7] + 0.5 * span[7]  # qd_2: half a span above, beyond the 10 % tolerance
    x[3, 6 + 1] = env.high[7] + 0.05 * span[7]  # within the tolerance: not flagged
    robot = est.robot
    inp = JointInputs.build(robot, x[:, :6], qd=x[:, 6:12], load_mass=x[:, 12],
                            cur=np.zeros((4, 6)))
    out = est.estimate(inp)
    _flag_is_or_of_mask(out)
    assert _named(out) == [[], [], ["qd_2"], []]
    assert out.sigma is None  # no calibrated interval to widen
    session = est.session()
    streamed = [session.step(inp.slice(slice(i, i + 1))) for i in range(4)]
    assert np.array_equal(np.concatenate([s.out_of_range for s in streamed]), out.out_of_range)


# --- sequence (continuum twin) ----------------------------------------------------------------------------------------

def test_sequence_names_the_tendon_channel():
    est = _bundle("continuum", "sequence-2")
    env = est.envelope
    assert env.channels == ("tendon_pos_1", "tendon_pos_3", "tendon_tension_1", "tendon_tension_2",
                            "tendon_tension_3", "tendon_tension_4")
    mid = 0.5 * (env.low + env.high)
    pos = np.zeros((3, 4))
    tension = np.zeros((3, 4))
    pos[:, 0], pos[:, 2] = mid[0], mid[1]
    tension[:] = mid[2:]
    tension[1, 2] = env.high[4] + 1.0 * (env.high[4] - env.low[4])  # tendon_tension_3 a whole span above
    out = est.estimate(JointInputs.build(est.robot, np.zeros((3, 2)), tendon_pos=pos, tendon_tension=tension))
    _flag_is_or_of_mask(out)
    assert _named(out) == [[], ["tendon_tension_3"], []]


# --- tool-gravity (lwr4: orientation network and the sensor's rated range) --------------------------------------------

def test_tool_gravity_names_the_saturated_sensor_axis():
    est = _bundle("lwr4", "tool-gravity-1")
    assert est.envelope is not None and est.envelope.channels[-6:] == ("ft_f_x", "ft_f_y", "ft_f_z", "ft_m_x",
                                                                       "ft_m_y", "ft_m_z")
    robot = est.robot
    q = np.zeros((2, robot.dof))
    ft = np.zeros((2, 6))
    ft[1, 4] = 2 * est.ft_range[4]  # m_y twice the rated torque
    out = est.estimate(JointInputs.build(robot, q, ft=ft))
    _flag_is_or_of_mask(out)
    assert "ft_m_y" in _named(out)[1] and "ft_m_y" not in _named(out)[0]
    assert [c for c in _named(out)[1] if c.startswith("ft_")] == ["ft_m_y"]


def test_sequence_intervals_are_constant_inside_and_widen_monotonically_outside():
    from service.estimators.sequence import SequenceEstimator
    from service.estimators.uncertainty import ConformalIntervals

    base = _bundle("continuum", "sequence-2")
    intervals = ConformalIntervals(0.9, (0.05, 0.07), (1.0, 1.0))  # constant half-widths of f_x, f_y (N)
    est = SequenceEstimator(base.robot, base.session_ort, window=base.window, low=base.low, high=base.high,
                            out_mean=base.out_mean, out_std=base.out_std, inputs=base.inputs, outputs=base.outputs,
                            intervals=intervals)
    env = est.envelope
    mid = 0.5 * (env.low + env.high)
    beyond = np.array([0.0, 0.0, 0.1, 0.3, 1.0])  # tendon_tension_3 this many spans beyond the 5 % band
    n = beyond.size
    pos, tension = np.zeros((n, 4)), np.zeros((n, 4))
    pos[:, 0], pos[:, 2] = mid[0], mid[1]
    tension[:] = mid[2:]
    span = env.high[4] - env.low[4]
    tension[:, 2] = np.where(beyond > 0, env.high[4] + (est.range_margin + beyond) * span, mid[4])
    inp = JointInputs.build(est.robot, np.zeros((n, 2)), tendon_pos=pos, tendon_tension=tension)
    out = est.estimate(inp)
    _flag_is_or_of_mask(out)
    expected = np.zeros((n, 6))
    expected[:, :2] = np.array([0.05, 0.07]) * (1 + SIGMA_GROWTH * beyond)[:, None]
    assert np.allclose(out.sigma, expected)
    assert np.array_equal(out.sigma[:2], np.tile([0.05, 0.07, 0, 0, 0, 0], (2, 1)))  # inside: exactly calibrated
    session = est.session()
    streamed = np.concatenate([session.step(inp.slice(slice(i, i + 1))).sigma for i in range(n)])
    assert np.array_equal(streamed, out.sigma)
    assert base.estimate(inp).sigma is None  # a bundle without intervals answers none
