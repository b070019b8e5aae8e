"""Derived joint velocities/accelerations: the stated error holds, zero phase, the causal delay, stream == batch."""

import numpy as np
import pytest

from service.errors import RecordingError
from service.physics.derivatives import (
    CAUSAL_METHOD,
    OFFLINE_METHOD,
    CausalDifferentiator,
    DerivationInfo,
    DerivativeError,
    default_cutoff_hz,
    derive_causal,
    derive_offline,
    expected_error,
    noise_gain,
    quantization_noise_std,
)
from service.recordings import Recording, derive_missing, load_recording, save_recording

# Joint motion: a sum of sines per joint (Hz, rad), well inside a 50 Hz pass band but with real jerk.
FREQS = np.array([0.7, 2.3, 5.1])
AMPS = np.array([0.5, 0.2, 0.05])


def _motion(t, phase):
    """q [N, n] rad and its exact qd, qdd for phases [n, 3]: q_j = sum_i A_i sin(2 pi f_i t + phase_ji)."""
    w = 2 * np.pi * FREQS
    arg = w * t[:, None, None] + phase[None]
    q = np.sum(AMPS * np.sin(arg), axis=2)
    qd = np.sum(AMPS * w * np.cos(arg), axis=2)
    qdd = np.sum(-AMPS * w**2 * np.sin(arg), axis=2)
    return q, qd, qdd


def _encoder(q, counts_per_rev):
    """Positions as an incremental encoder reports them: rounded to whole counts."""
    step = 2 * np.pi / counts_per_rev
    return np.round(q / step) * step, step


def _interior(t, info, episode=None):
    """Rows farther than info.edge_s from every episode end."""
    ep = np.zeros(len(t), int) if episode is None else np.asarray(episode)
    keep = np.zeros(len(t), bool)
    for e in np.unique(ep):
        rows = np.flatnonzero(ep == e)
        te = t[rows]
        keep[rows] = (te - te[0] > info.edge_s) & (te[-1] - te > info.edge_s)
    return keep


def _rms(x):
    return float(np.sqrt(np.mean(np.square(x))))


@pytest.mark.parametrize(("rate_hz", "counts", "cutoff_hz"), [(1000.0, 2**16, None), (1000.0, 2**14, 20.0),
                                                              (200.0, 2**12, None)])
def test_noisy_encoder_qdd_is_within_the_stated_error(rate_hz, counts, cutoff_hz):
    rng = np.random.default_rng(3)
    t = np.arange(int(30 * rate_hz)) / rate_hz
    q_true, qd_true, qdd_true = _motion(t, rng.uniform(0, 2 * np.pi, (4, 3)))
    q, step = _encoder(q_true, counts)
    res = derive_offline(t, q, cutoff_hz=cutoff_hz)
    info = res.info
    assert info.cutoff_hz == (cutoff_hz or default_cutoff_hz(rate_hz)) and info.delay_s == 0.0
    noise = quantization_noise_std(step)
    inner = _interior(t, info)
    for channel, got, true in (("qdd", res.qdd, qdd_true), ("qd", res.qd, qd_true)):
        stated = expected_error(info, noise, FREQS, AMPS, channel=channel).rms
        measured = _rms((got - true)[inner])
        # The statement is an expectation, not a bound: the measured rms lies close to it on either side.
        assert 0.8 * stated <= measured <= 1.2 * stated, (channel, measured, stated)
    naive = np.diff(q, 2, axis=0) * rate_hz**2
    assert _rms(naive - qdd_true[1:-1]) > 10 * _rms((res.qdd - qdd_true)[inner])


def test_white_noise_alone_comes_out_with_the_noise_gain():
    rng = np.random.default_rng(4)
    rate, sigma = 1000.0, 1e-4
    t = np.arange(60_000) / rate
    q = rng.normal(0.0, sigma, (len(t), 2))
    off = derive_offline(t, q)
    causal = derive_causal(t, q)
    for res in (off, causal):
        inner = _interior(t, res.info)
        for channel in ("qd", "qdd"):
            got = _rms(getattr(res, channel)[inner])
            assert got == pytest.approx(sigma * noise_gain(res.info, channel), rel=0.03), (res.info.method, channel)
    # The naive second difference's gain is sqrt(6) / h²: the filter removes most of it.
    assert noise_gain(off.info, "qdd") < 0.01 * np.sqrt(6) * rate**2


def test_zero_phase_has_no_lag_and_the_causal_filter_lags_by_its_stated_delay():
    rate, f = 1000.0, 2.0
    t = np.arange(10_000) / rate
    w = 2 * np.pi * f
    q = np.sin(w * t)[:, None]
    off = derive_offline(t, q)
    causal = derive_causal(t, q)

    def phase_lag(x, rows):  # lag (s) of x against -w² sin(w t), from its sine and cosine projections
        s, c = np.sin(w * t[rows]), np.cos(w * t[rows])
        a, b = np.linalg.lstsq(np.column_stack([s, c]), x[rows], rcond=None)[0]
        return float(np.arctan2(-b, a) / w), float(np.hypot(a, b))

    lag, amp = phase_lag(-off.qdd[:, 0], _interior(t, off.info))
    # The amplitude error is the stated one (the central differences' (w h)² / 12), bias_rms = amplitude / sqrt 2.
    stated = np.sqrt(2) * expected_error(off.info, 0.0, [f], [1.0]).bias_rms
    assert abs(lag) < 1e-7 and abs(amp - w**2) == pytest.approx(stated, rel=0.01)
    lag, amp = phase_lag(-causal.qdd[:, 0], _interior(t, causal.info))
    assert lag == pytest.approx(causal.info.delay_s, rel=0.01) and amp == pytest.approx(w**2, rel=1e-3)


def test_causal_derivative_converges_to_the_delayed_truth_within_the_stated_error():
    rng = np.random.default_rng(5)
    rate = 1000.0
    t = np.arange(20_000) / rate
    phase = rng.uniform(0, 2 * np.pi, (2, 3))
    q, _, _ = _motion(t, phase)
    res = derive_causal(t, q)
    info = res.info
    assert info.method == CAUSAL_METHOD and info.delay_s > 0
    _, qd_late, qdd_late = _motion(t - info.delay_s, phase)
    _, _, qdd_now = _motion(t, phase)
    settled = t > info.edge_s
    stated = expected_error(info, 0.0, FREQS, AMPS).rms
    err = _rms((res.qdd - qdd_late)[settled])
    assert err <= 1.1 * stated and stated < 0.01 * _rms(qdd_late)
    assert _rms((res.qd - qd_late)[settled]) <= 1.1 * expected_error(info, 0.0, FREQS, AMPS, channel="qd").rms
    # Compared with the undelayed truth the error is many times larger: the delay is real and stated.
    assert _rms((res.qdd - qdd_now)[settled]) > 10 * err


def test_stream_equals_the_batch_run_sample_by_sample():
    rng = np.random.default_rng(6)
    rate = 500.0
    episode = np.repeat([3, 4], [700, 400])
    t = np.concatenate([np.arange(700), np.arange(400) + 0.25]) / rate
    q = np.cumsum(rng.normal(0, 1e-3, (len(t), 3)), axis=0)
    batch = derive_causal(t, q, episode=episode, cutoff_hz=30.0)
    stream = CausalDifferentiator(3, rate, cutoff_hz=30.0)
    assert stream.info == batch.info
    qd, qdd = np.empty_like(q), np.empty_like(q)
    for k in range(len(t)):
        if k and episode[k] != episode[k - 1]:
            stream.reset()
        qd[k], qdd[k] = stream.step(q[k], t[k])
    # Equal to rounding: the stream evaluates the same recursion as one matrix product per sample.
    np.testing.assert_allclose(qd, batch.qd, rtol=1e-9, atol=1e-9 * np.abs(batch.qd).max())
    np.testing.assert_allclose(qdd, batch.qdd, rtol=1e-9, atol=1e-9 * np.abs(batch.qdd).max())


def test_stream_refuses_a_gap_until_reset():
    stream = CausalDifferentiator(2, 1000.0)
    stream.step([0.0, 0.0], 0.0)
    stream.step([0.0, 0.0], 0.001)
    with pytest.raises(DerivativeError, match=r"step of 0.005 s .* call reset\(\) after a gap"):
        stream.step([0.0, 0.0], 0.006)
    stream.reset()
    qd, qdd = stream.step([1.0, 2.0], 0.006)
    assert np.abs(qd).max() < 1e-9 and np.abs(qdd).max() < 1e-6  # restarted at rest on the new position
    with pytest.raises(DerivativeError, match=r"shape \(3,\), expected \(2,\)"):
        stream.step([0.0, 0.0, 0.0], 0.007)


def test_episodes_are_differentiated_separately():
    rate = 1000.0
    t = np.concatenate([np.arange(800), np.arange(800)]) / rate
    episode = np.repeat([0, 1], 800)
    q = np.where(episode[:, None] == 0, 0.0, 1.0) + 0.1 * np.sin(2 * np.pi * t)[:, None]
    res = derive_offline(t, q, episode=episode)
    # A derivative across the 1 rad step between the episodes would reach hundreds of rad/s.
    assert np.abs(res.qd).max() < 0.7 and np.abs(res.qdd).max() < 5.0


def test_uneven_time_stamps_are_resampled_and_a_gap_is_refused():
    rng = np.random.default_rng(7)
    rate = 1000.0
    t = np.cumsum(rng.uniform(0.6, 1.4, 5000)) / rate
    q, qd_true, qdd_true = _motion(t, rng.uniform(0, 2 * np.pi, (2, 3)))
    res = derive_offline(t, q)
    assert res.info.resampled_episodes == (0,)
    assert res.info.rate_hz == pytest.approx(rate, rel=0.02)
    inner = _interior(t, res.info)
    # Clean positions: what remains is the filter's bias (stated) plus the spline's interpolation error (small).
    assert _rms((res.qdd - qdd_true)[inner]) < 1.5 * expected_error(res.info, 0.0, FREQS, AMPS).rms
    t_gap = t.copy()
    t_gap[2000:] += 0.02  # 20 ms without samples, at a 50 Hz cut-off
    with pytest.raises(DerivativeError, match=r"gap of 0.02\d* s in episode 0 before row 2000 .* split the episode"):
        derive_offline(t_gap, q)


def test_short_episodes_and_bad_cutoffs_are_refused_or_stated():
    t = np.array([0.0, 0.1, 0.0, 0.1, 0.2])
    q = np.array([[0.0], [0.2], [1.0], [1.1], [1.3]])
    res = derive_offline(t, q, episode=[0, 0, 1, 1, 1], channels=("qd",))
    assert res.info.unfiltered_episodes == (0,) and res.qd[0, 0] == pytest.approx(2.0)
    with pytest.raises(DerivativeError, match=r"episode 0 has two samples \(row 0\): cannot derive qdd"):
        derive_offline(t, q, episode=[0, 0, 1, 1, 1])
    with pytest.raises(DerivativeError, match=r"cut-off 4 Hz: must lie in \(0, 2.5\] Hz"):
        derive_offline(t[2:], q[2:], cutoff_hz=4.0)
    assert default_cutoff_hz(1000.0) == 50.0 and default_cutoff_hz(200.0) == 20.0
    assert default_cutoff_hz(5000.0) == 50.0


def test_info_round_trips_through_a_dict():
    res = derive_offline(np.arange(100) / 100.0, np.zeros((100, 1)))
    d = res.info.to_dict()
    assert DerivationInfo.from_dict(d) == res.info and d["method"] == OFFLINE_METHOD
    with pytest.raises(DerivativeError, match="unknown key 'window'"):
        DerivationInfo.from_dict({**d, "window": 5})


# --- recordings ----------------------------------------------------------------------------------------------


def _position_only_recording(dof=7, n=3000, rate=500.0):
    rng = np.random.default_rng(8)
    t = np.concatenate([np.arange(n // 2), np.arange(n - n // 2)]) / rate
    episode = np.repeat([0, 1], [n // 2, n - n // 2])
    q, qd, qdd = _motion(t, rng.uniform(0, 2 * np.pi, (dof, 3)))
    rec = Recording.from_arrays(robot="iiwa7", t=t, episode=episode, q=q, tau=np.zeros((n, dof)))
    return rec, qd, qdd


@pytest.mark.parametrize("suffix", [".parquet", ".csv"])
def test_derivation_metadata_round_trips_through_save_and_load(tmp_path, suffix):
    rec, _, qdd_true = _position_only_recording()
    assert rec.derived >= {"qd"} and rec.qdd is None
    assert DerivationInfo.from_dict(rec.derivation).channels == ("qd",)
    full = derive_missing(rec)
    info = DerivationInfo.from_dict(full.derivation)
    assert full.derived >= {"qd", "qdd"} and info.channels == ("qd", "qdd") and info.cutoff_hz == 50.0
    inner = _interior(np.asarray(full.t), info, full.episode)
    assert _rms((full.qdd - qdd_true)[inner]) <= 1.2 * expected_error(info, 0.0, FREQS, AMPS).rms
    np.testing.assert_array_equal(full.qd, rec.qd)  # the same filter as on load: qd unchanged
    back = load_recording(save_recording(full, tmp_path / f"rec{suffix}"))
    assert back.derived == full.derived and dict(back.derivation) == dict(full.derivation)
    assert DerivationInfo.from_dict(back.derivation) == info
    np.testing.assert_array_equal(back.qdd, full.qdd)
    assert derive_missing(back) is back  # nothing missing any more


def test_derive_missing_never_replaces_recorded_channels():
    rec, qd_true, _ = _position_only_recording(n=1000)
    given = Recording.from_arrays(robot="iiwa7", t=rec.t, episode=rec.episode, q=rec.q, qd=qd_true,
                                  tau=np.zeros_like(qd_true))
    assert "qd" not in given.derived and given.derivation is None
    out = derive_missing(given)
    np.testing.assert_array_equal(out.qd, qd_true)
    assert "qdd" in out.derived and "qd" not in out.derived
    assert DerivationInfo.from_dict(out.derivation).channels == ("qdd",)
    assert derive_missing(out) is out
    slower = derive_missing(rec, cutoff_hz=10.0)
    assert DerivationInfo.from_dict(slower.derivation).cutoff_hz == 10.0 and not np.array_equal(slower.qd, rec.qd)


def test_recording_with_a_gap_names_the_column_and_row():
    dof = 7
    t = np.arange(200) / 100.0
    t[100:] += 0.1
    with pytest.raises(RecordingError, match=r"column 't': gap of 0.11 s in episode 0 before row 100"):
        Recording.from_arrays(robot="iiwa7", t=t, q=np.zeros((200, dof)), tau=np.zeros((200, dof)))
