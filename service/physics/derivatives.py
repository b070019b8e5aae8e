"""Joint velocities and accelerations from joint positions, for recordings that log positions only.

Real robots often log encoder positions and nothing else; differentiating them naively amplifies the encoder
noise (a second difference multiplies white noise of std sigma by sqrt(6)/h²: at 1 kHz, 5e-5 rad of encoder noise
becomes 120 rad/s² of qdd noise). Both methods here low-pass the positions with a Butterworth filter and then take
finite differences of the filtered positions; the low-pass bounds the noise and the filter is documented by
`DerivationInfo`, so a derived channel says how it was made.

Offline (`derive_offline`, zero phase): per episode, y = filtfilt(butter(order 4, cutoff_hz), q), then
    qd[k]  = (y[k+1] - y[k-1]) / (2 h)             rad/s   (m/s for a prismatic joint)
    qdd[k] = (y[k+1] - 2 y[k] + y[k-1]) / h²       rad/s²  (m/s²)
with h = 1 / rate_hz. The forward-backward pass squares the filter's magnitude, |H_zp(f)| = |H(f)|², and
cancels its phase: no delay. At cutoff_hz the zero-phase response is 1/2 (-6 dB); it is maximally flat below,
so motion well below the cut-off passes nearly unchanged (attenuation about (f / cutoff)^8: 1e-8 at cutoff/10,
1.4e-4 at cutoff/3, 3.7e-3 at cutoff/2), and it falls with f^-8 above.
Why not Savitzky-Golay (scipy.signal.savgol_filter, deriv=2): at the same -3 dB bandwidth its qdd noise gain is
2.3 times larger (measured: 2.16 vs 0.93 × f3dB^2.5 at 1 kHz), because its stopband has sidelobes that the
second derivative's f² weighting turns into noise; the Butterworth stopband falls monotonically.
Episode ends: the filter needs samples beyond the ends. They are made from the data: with p the least-squares
quintic through the last 2 cut-off periods of samples, the padding at distance u beyond the end is
pad(u) = p(-u) + p(u) - q(u): the local polynomial extrapolated plus the data's deviation from it reflected
through the end (so q, qd and qdd continue smoothly and the padding's noise has the data's statistics); scipy's
odd extension then adds 3 cut-off periods more, so the filter's start-up transient dies out before the data.
(The plain odd reflection 2 q(0) - q(u) keeps q and qd continuous but flips qdd at the end.) Within `edge_s`
(2 cut-off periods) of an episode end the result rests on that one-sided fit: its error there is larger than
`expected_error` states (measured: 25x in the first half period at 20 Hz, back to within 6 % after 1.5 periods).

Cut-off rule (`default_cutoff_hz`): cutoff_hz = min(0.1 × rate_hz, 50 Hz). A tenth of the sample rate keeps the
finite differences accurate in the pass band (relative error (2 pi f h)²/6 for qd, /12 for qdd: below 0.7 % at
cutoff/2) and 50 Hz is above the motion content of arm trajectories; a recording with faster motion (impacts,
hopping legs) should state a higher cut-off.

Time stamps: an episode whose steps all lie within 1 % of the median step is treated as uniform (h = the mean
step). Otherwise (jitter) the positions are resampled by a cubic spline onto a uniform grid at the recording's
rate, differentiated there and the derivatives interpolated back onto the recorded stamps by cubic splines; the
episodes that were resampled are listed in `DerivationInfo.resampled_episodes`. A step longer than a quarter of
the cut-off period is a gap in the data, not jitter: it is refused (DerivativeError naming `t`, the episode and
the row), since any value inside it would be invented; split the episode there.

Causal (`CausalDifferentiator`, streaming; `derive_causal` is the same filter on a whole array): a second-order
Butterworth low-pass y = H(q) run sample by sample, then
    qd[k]  = (y[k] - y[k-2]) / (2 h),   qdd[k] = (y[k] - 2 y[k-1] + y[k-2]) / h²,
both centred on sample k-1, so both lag the true derivative by the same delay
    delay_s = tau_H(0) + h,  tau_H(0) = sqrt(2) / (2 pi cutoff_hz) for the second-order Butterworth
(the filter's group delay at low frequency, computed from the digital filter, plus one sample).

Expected error (`expected_error`): white noise of std sigma on q gives derived-channel noise of std
    sigma × sqrt((1/pi) ∫_0^pi |G(w)|² dw),   w = 2 pi f h,
where G is the whole linear operator (filter and difference) on one sample of q; a sinusoid A sin(2 pi f t) in q
gives an error of amplitude A |G(2 pi f h) - (j 2 pi f)^k e^(-j 2 pi f delay_s)| in the k-th derivative (for the
causal method: measured against the true derivative delayed by delay_s). The rms of both, away from the episode
ends, is the statement a derived channel comes with.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import signal
from scipy.interpolate import CubicSpline

from service.errors import WrenchError

#: Default cut-off as a fraction of the sample rate, and its cap (Hz): see the module docstring.
DEFAULT_CUTOFF_FRACTION = 0.1
DEFAULT_CUTOFF_CAP_HZ = 50.0
#: Highest cut-off accepted, as a fraction of the sample rate (above it the differences are no derivative).
MAX_CUTOFF_FRACTION = 0.25
#: Butterworth orders: 4 for the zero-phase filter (8 after the forward-backward pass), 2 for the causal one
#: (its delay grows with the order).
OFFLINE_ORDER = 4
CAUSAL_ORDER = 2
#: Steps within this fraction of the median step count as a uniform sampling.
UNIFORM_TOLERANCE = 0.01
#: A step longer than this fraction of the cut-off period is a gap, refused.
GAP_CUTOFF_PERIODS = 0.25
#: End padding: a quintic fitted over EDGE_WINDOW_PERIODS cut-off periods of data at each episode end carries
#: the episode PAD_CUTOFF_PERIODS periods further (see `_end_pad`); scipy's odd extension adds ODD_PAD_CUTOFF_PERIODS
#: more, so that the filter's start-up transient (a 4th-order Butterworth decays with a time constant of
#: 1 / (2 pi sin(pi/8) cutoff) = 0.42 / cutoff) has decayed below 1e-3 before it reaches the padding.
EDGE_POLY_ORDER = 5
EDGE_WINDOW_PERIODS = 2.0
PAD_CUTOFF_PERIODS = 3.0
ODD_PAD_CUTOFF_PERIODS = 3.0
#: Distance from an episode end, in cut-off periods, within which the end padding still shows in the result.
EDGE_CUTOFF_PERIODS = 2.0
#: The causal filter refuses a step that differs from 1 / rate_hz by more than this fraction.
MAX_STREAM_JITTER = 0.25

OFFLINE_METHOD = "butterworth_zero_phase+central_difference"
CAUSAL_METHOD = "butterworth_causal+backward_difference"
CHANNELS = ("qd", "qdd")


class DerivativeError(WrenchError):
    """Joint positions cannot be differentiated as asked: names the channel and the problem."""

    def __init__(self, channel: str, problem: str):
        self.channel = channel
        self.problem = problem
        super().__init__(f"deriving from {channel!r}: {problem}")


@dataclass(frozen=True)
class DerivationInfo:
    """How derived joint velocities/accelerations were made: recording metadata, and input of `expected_error`.

    method: OFFLINE_METHOD or CAUSAL_METHOD; rate_hz: the sample rate the filter ran at (Hz); cutoff_hz: the
    Butterworth design frequency (Hz); order: its order (before the forward-backward pass); delay_s: lag of the
    derived channels behind the true derivative (s; 0 for the zero-phase method); channels: the derived channels
    ("qd", "qdd"); edge_s: within this time of an episode end (for the causal filter: of its start) the error
    exceeds `expected_error` (s);
    resampled_episodes: episodes with non-uniform time stamps, resampled onto the uniform grid;
    unfiltered_episodes: 2-sample episodes, where qd is the plain difference (nothing to filter).
    """

    method: str
    rate_hz: float
    cutoff_hz: float
    order: int
    delay_s: float
    channels: tuple[str, ...]
    edge_s: float = 0.0
    resampled_episodes: tuple[int, ...] = ()
    unfiltered_episodes: tuple[int, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (lists for tuples), as stored in a recording's `derivation` metadata."""
        return {"method": self.method, "rate_hz": self.rate_hz, "cutoff_hz": self.cutoff_hz, "order": self.order,
                "delay_s": self.delay_s, "channels": list(self.channels), "edge_s": self.edge_s,
                "resampled_episodes": list(self.resampled_episodes),
                "unfiltered_episodes": list(self.unfiltered_episodes)}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> DerivationInfo:
        """Inverse of `to_dict`; raises DerivativeError naming a missing or unknown key."""
        keys = {"method", "rate_hz", "cutoff_hz", "order", "delay_s", "channels", "edge_s", "resampled_episodes",
                "unfiltered_episodes"}
        unknown = sorted(set(data) - keys)
        missing = sorted({"method", "rate_hz", "cutoff_hz", "order", "delay_s", "channels"} - set(data))
        if unknown or missing:
            what = f"unknown key {unknown[0]!r}" if unknown else f"missing key {missing[0]!r}"
            raise DerivativeError("q", f"derivation record: {what} (keys: {', '.join(sorted(keys))})")
        return cls(method=str(data["method"]), rate_hz=float(data["rate_hz"]), cutoff_hz=float(data["cutoff_hz"]),
                   order=int(data["order"]), delay_s=float(data["delay_s"]),
                   channels=tuple(str(c) for c in data["channels"]), edge_s=float(data.get("edge_s", 0.0)),
                   resampled_episodes=tuple(int(e) for e in data.get("resampled_episodes", ())),
                   unfiltered_episodes=tuple(int(e) for e in data.get("unfiltered_episodes", ())))

    def describe(self) -> str:
        """One line for a console: method, cut-off, delay."""
        kind = "zero-phase" if self.method == OFFLINE_METHOD else "causal"
        text = (f"{', '.join(self.channels)} from q: Butterworth order {self.order} {kind} low-pass, cut-off "
                f"{self.cutoff_hz:.4g} Hz at {self.rate_hz:.4g} Hz, "
                f"{'central' if kind == 'zero-phase' else 'backward'} differences, delay {self.delay_s * 1e3:.3g} ms")
        if self.resampled_episodes:
            text += f"; {len(self.resampled_episodes)} episode(s) with uneven time stamps resampled"
        return text


@dataclass(frozen=True)
class Derivatives:
    """Derived joint velocity qd [N, n] (rad/s, m/s) and acceleration qdd [N, n] (rad/s², m/s²); None if not asked."""

    qd: np.ndarray | None
    qdd: np.ndarray | None
    info: DerivationInfo


@dataclass(frozen=True)
class ExpectedError:
    """Expected rms error of a derived channel away from the episode ends (rad/s or rad/s² per joint unit).

    noise_rms: from the position noise through the filter; bias_rms: from the filter's attenuation (and the
    finite differences) at the signal's frequencies; rms = sqrt(noise_rms² + bias_rms²).
    """

    noise_rms: float
    bias_rms: float

    @property
    def rms(self) -> float:
        return math.hypot(self.noise_rms, self.bias_rms)


def default_cutoff_hz(rate_hz: float) -> float:
    """cutoff_hz = min(DEFAULT_CUTOFF_FRACTION × rate_hz, DEFAULT_CUTOFF_CAP_HZ), Hz."""
    return float(min(DEFAULT_CUTOFF_FRACTION * rate_hz, DEFAULT_CUTOFF_CAP_HZ))


def quantization_noise_std(step: float) -> float:
    """Std of the rounding error of an encoder with resolution `step` (rad or m per count): step / sqrt(12).

    White as long as the joint moves over many counts between samples; a joint at rest shows no noise at all.
    """
    return float(step) / math.sqrt(12.0)


def _episode_blocks(episode: np.ndarray) -> list[tuple[int, int]]:
    starts = np.concatenate(([0], np.flatnonzero(np.diff(episode) != 0) + 1))
    stops = np.concatenate((starts[1:], [episode.shape[0]]))
    return list(zip(starts.tolist(), stops.tolist(), strict=True))


def sample_rate_hz(t: np.ndarray, episode: np.ndarray | None = None) -> float:
    """1 / median time step within episodes, Hz, rounded to 9 significant digits.

    (Time stamps k / 200 give 200, not 200.00000000000426.) Raises DerivativeError if no episode has two samples.
    """
    t = np.asarray(t, dtype=float)
    ep = np.zeros(t.shape[0], dtype=np.int64) if episode is None else np.asarray(episode)
    steps = [np.diff(t[a:b]) for a, b in _episode_blocks(ep) if b - a >= 2]
    if not steps:
        raise DerivativeError("t", "no episode has two samples: there is no sample rate to differentiate at")
    step = float(np.median(np.concatenate(steps)))
    if not step > 0:
        raise DerivativeError("t", "time stamps do not increase within an episode")
    return float(f"{1.0 / step:.9g}")


def _check_cutoff(rate_hz: float, cutoff_hz: float | None) -> float:
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise DerivativeError("t", f"sample rate {rate_hz!r} Hz: must be a positive number")
    if cutoff_hz is None:
        return default_cutoff_hz(rate_hz)
    cutoff = float(cutoff_hz)
    if not (cutoff > 0 and cutoff <= MAX_CUTOFF_FRACTION * rate_hz):
        raise DerivativeError("q", f"cut-off {cutoff_hz:.6g} Hz: must lie in (0, {MAX_CUTOFF_FRACTION * rate_hz:.6g}] "
                                   f"Hz ({MAX_CUTOFF_FRACTION:g} × the {rate_hz:.6g} Hz sample rate)")
    return cutoff


# -----------------------------------------------------------------------------------------------------------
# Offline, zero phase


def _end_polynomial(x: np.ndarray, window: int) -> np.ndarray:
    """Coefficients [p + 1, n] of the least-squares polynomial in the sample index s (0 at x[0]) through x[:window].

    Degree p = EDGE_POLY_ORDER, lower for an episode too short for it.
    """
    s = np.arange(window, dtype=float)
    return np.polynomial.polynomial.polyfit(s, x[:window], min(EDGE_POLY_ORDER, window - 1))


def _end_pad(x: np.ndarray, pad: int, window: int) -> np.ndarray:
    """pad samples before x[0] [pad, n]: p(-u) + p(u) - x(u), u = pad .. 1 samples, p the polynomial fitted there.

    The local polynomial extrapolated, plus the data's deviation from it reflected through the end: q, qd and qdd
    continue smoothly into the padding and the noise there has the statistics of the data's.
    """
    coef = _end_polynomial(x, window)
    u = np.arange(pad, 0, -1, dtype=float)
    P = np.polynomial.polynomial
    return P.polyval(-u, coef).T + P.polyval(u, coef).T - x[pad:0:-1]


def _zero_phase_uniform(x: np.ndarray, h: float, sos: np.ndarray, cutoff_hz: float
                        ) -> tuple[np.ndarray, np.ndarray]:
    """(qd, qdd) of one uniformly sampled episode x [n >= 3, dof]: padded filtfilt and central differences."""
    n = x.shape[0]
    rate = 1.0 / h
    pad = int(min(n - 1, math.ceil(PAD_CUTOFF_PERIODS * rate / cutoff_hz)))
    window = int(min(n, max(EDGE_POLY_ORDER + 2, math.ceil(EDGE_WINDOW_PERIODS * rate / cutoff_hz))))
    left = _end_pad(x, pad, window)
    right = _end_pad(x[::-1], pad, window)[::-1]
    xp = np.concatenate([left, x, right])
    odd = int(min(xp.shape[0] - 1, math.ceil(ODD_PAD_CUTOFF_PERIODS * rate / cutoff_hz)))
    y = signal.sosfiltfilt(sos, xp, axis=0, padtype="odd", padlen=odd)
    core = slice(pad, pad + n)
    prev, cur, nxt = y[pad - 1:pad + n - 1], y[core], y[pad + 1:pad + n + 1]
    return (nxt - prev) / (2.0 * h), (nxt - 2.0 * cur + prev) / (h * h)


def derive_offline(t: Any, q: Any, *, episode: Any = None, cutoff_hz: float | None = None,
                   rate_hz: float | None = None, channels: Iterable[str] = CHANNELS) -> Derivatives:
    """Zero-phase qd [N, n] (rad/s) and qdd [N, n] (rad/s²) of joint positions q [N, n] (rad) sampled at t [N] (s).

    Each episode (contiguous equal values of `episode` [N], default one episode) is differentiated on its own,
    never across a boundary. `rate_hz` defaults to 1 / the median step within episodes, `cutoff_hz` to
    `default_cutoff_hz(rate_hz)`. The equations, the end handling and the resampling of uneven time stamps are
    those of the module docstring. Raises DerivativeError for a single-sample episode, qdd of a 2-sample episode,
    a gap in the time stamps or a cut-off above MAX_CUTOFF_FRACTION × rate_hz.
    """
    wanted = tuple(c for c in CHANNELS if c in set(channels))
    unknown = sorted(set(channels) - set(CHANNELS))
    if unknown or not wanted:
        raise DerivativeError("q", f"channels {sorted(set(channels))}: choose among {', '.join(CHANNELS)}")
    t = np.asarray(t, dtype=float)
    q = np.asarray(q, dtype=float)
    if t.ndim != 1 or q.ndim != 2 or q.shape[0] != t.shape[0]:
        raise DerivativeError("q", f"expected t [N] and q [N, n], got {t.shape} and {q.shape}")
    ep = np.zeros(t.shape[0], dtype=np.int64) if episode is None else np.asarray(episode)
    rate = float(rate_hz) if rate_hz is not None else sample_rate_hz(t, ep)
    cutoff = _check_cutoff(rate, cutoff_hz)
    sos = signal.butter(OFFLINE_ORDER, cutoff, btype="low", fs=rate, output="sos")
    h_nominal = 1.0 / rate
    qd = np.empty_like(q) if "qd" in wanted else None
    qdd = np.empty_like(q) if "qdd" in wanted else None
    resampled: list[int] = []
    unfiltered: list[int] = []
    for start, stop in _episode_blocks(ep):
        ep_id, count = int(ep[start]), stop - start
        if count < 2 or (count < 3 and qdd is not None):
            channel = "qd" if count < 2 else "qdd"
            raise DerivativeError("q", f"episode {ep_id} has {'a single sample' if count < 2 else 'two samples'} "
                                       f"(row {start}): cannot derive {channel}; give {channel}_ columns")
        te, xe = t[start:stop], q[start:stop]
        steps = np.diff(te)
        if np.any(steps <= 0):
            row = start + int(np.argmax(steps <= 0)) + 1
            raise DerivativeError("t", f"not strictly increasing within episode {ep_id} at row {row}")
        if count == 2:  # nothing to filter: the plain difference, stated in the info
            assert qd is not None
            qd[start:stop] = (xe[1] - xe[0]) / steps[0]
            unfiltered.append(ep_id)
            continue
        longest = int(np.argmax(steps))
        if steps[longest] > GAP_CUTOFF_PERIODS / cutoff:
            raise DerivativeError("t", f"gap of {steps[longest]:.6g} s in episode {ep_id} before row "
                                       f"{start + longest + 1} (median step {float(np.median(steps)):.6g} s): longer "
                                       f"than a quarter of the {cutoff:.4g} Hz cut-off period, the derivative inside "
                                       "it would be invented; split the episode at that row")
        if np.max(np.abs(steps - h_nominal)) <= UNIFORM_TOLERANCE * h_nominal:
            d1, d2 = _zero_phase_uniform(xe, (te[-1] - te[0]) / (count - 1), sos, cutoff)
        else:
            m = max(3, int(round((te[-1] - te[0]) * rate)) + 1)
            grid = np.linspace(te[0], te[-1], m)
            g1, g2 = _zero_phase_uniform(CubicSpline(te, xe, axis=0)(grid), (te[-1] - te[0]) / (m - 1), sos, cutoff)
            d1, d2 = CubicSpline(grid, g1, axis=0)(te), CubicSpline(grid, g2, axis=0)(te)
            resampled.append(ep_id)
        if qd is not None:
            qd[start:stop] = d1
        if qdd is not None:
            qdd[start:stop] = d2
    info = DerivationInfo(method=OFFLINE_METHOD, rate_hz=rate, cutoff_hz=cutoff, order=OFFLINE_ORDER, delay_s=0.0,
                          channels=wanted, edge_s=EDGE_CUTOFF_PERIODS / cutoff, resampled_episodes=tuple(resampled),
                          unfiltered_episodes=tuple(unfiltered))
    return Derivatives(qd=qd, qdd=qdd, info=info)


# -----------------------------------------------------------------------------------------------------------
# Causal, streaming


def _causal_design(rate_hz: float, cutoff_hz: float | None) -> tuple[np.ndarray, DerivationInfo]:
    cutoff = _check_cutoff(rate_hz, cutoff_hz)
    sos = signal.butter(CAUSAL_ORDER, cutoff, btype="low", fs=rate_hz, output="sos")
    b, a = signal.sos2tf(sos)
    # Group delay at a frequency far below the cut-off: the lag of slow motion (samples -> s), plus the one
    # sample by which the three-point differences are centred behind the newest sample.
    _, gd = signal.group_delay((b, a), w=[1e-4 * cutoff], fs=rate_hz)
    delay = float(gd[0]) / rate_hz + 1.0 / rate_hz
    info = DerivationInfo(method=CAUSAL_METHOD, rate_hz=float(rate_hz), cutoff_hz=cutoff, order=CAUSAL_ORDER,
                          delay_s=delay, channels=CHANNELS, edge_s=EDGE_CUTOFF_PERIODS / cutoff + delay)
    return sos, info


class CausalDifferentiator:
    """Streaming qd (rad/s) and qdd (rad/s²) of `dof` joint positions at `rate_hz`, lagging by `info.delay_s`.

    y = H(q) (second-order Butterworth at cutoff_hz, direct form II transposed: y = b0 x + z1,
    z1' = b1 x - a1 y + z2, z2' = b2 x - a2 y), qd = (y_k - y_{k-2}) / 2h, qdd = (y_k - 2 y_{k-1} + y_{k-2}) / h².
    One step is one 6x5 matrix product on the stacked [x, z1, z2, y_{k-1}, y_{k-2}] (a few µs at 7 joints). The
    first sample after construction or `reset()` sets the filter to rest at that position (qd = qdd = 0 there), as
    `derive_causal` does for a whole array; the two agree to rounding. A step that differs from 1 / rate_hz by more
    than MAX_STREAM_JITTER is refused (DerivativeError): reset after a gap.
    """

    __slots__ = ("dof", "info", "_M", "_zi", "_v", "_t", "_h", "_hmin", "_hmax")

    def __init__(self, dof: int, rate_hz: float, cutoff_hz: float | None = None):
        if int(dof) < 1:
            raise DerivativeError("q", f"dof {dof!r}: need at least one joint")
        sos, info = _causal_design(float(rate_hz), cutoff_hz)
        self.dof = int(dof)
        self.info = info
        b0, b1, b2, _, a1, a2 = (float(v) for v in sos[0])
        h = 1.0 / float(rate_hz)
        i2h, ih2 = 0.5 / h, 1.0 / (h * h)
        # Rows: qd, qdd, then the next state z1', z2', y_k, y_{k-1}; columns: x, z1, z2, y_{k-1}, y_{k-2}.
        self._M = np.array([
            [b0 * i2h, i2h, 0.0, 0.0, -i2h],
            [b0 * ih2, ih2, 0.0, -2.0 * ih2, ih2],
            [b1 - a1 * b0, -a1, 1.0, 0.0, 0.0],
            [b2 - a2 * b0, -a2, 0.0, 0.0, 0.0],
            [b0, 1.0, 0.0, 0.0, 0.0],
            [0.0, 0.0, 0.0, 1.0, 0.0],
        ])
        self._zi = signal.sosfilt_zi(sos)[0]  # filter state at rest for a unit input
        self._v = np.zeros((5, self.dof))
        self._h = h
        self._hmin = (1.0 - MAX_STREAM_JITTER) * h
        self._hmax = (1.0 + MAX_STREAM_JITTER) * h
        self._t: float | None = None

    def reset(self) -> None:
        """Forget the past: the next sample starts the filter again at rest."""
        self._t = None

    def step(self, q_row: Any, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(qd [dof] rad/s, qdd [dof] rad/s²) after the position sample q_row [dof] (rad) at time t (s)."""
        x = np.asarray(q_row, dtype=float)
        if x.shape != (self.dof,):
            raise DerivativeError("q", f"sample of shape {x.shape}, expected ({self.dof},)")
        v = self._v
        if self._t is None:
            v[1] = self._zi[0] * x
            v[2] = self._zi[1] * x
            v[3] = x
            v[4] = x
        else:
            dt = t - self._t
            if not self._hmin <= dt <= self._hmax:
                raise DerivativeError("t", f"step of {dt:.6g} s at t={t!r} s, the differentiator runs at "
                                           f"{self.info.rate_hz:.6g} Hz ({self._h:.6g} s per sample): call reset() "
                                           "after a gap, or build it for the stream's rate")
        self._t = t
        v[0] = x
        out = self._M @ v
        v[1:] = out[2:]
        return out[0], out[1]


def derive_causal(t: Any, q: Any, *, rate_hz: float | None = None, cutoff_hz: float | None = None,
                  episode: Any = None) -> Derivatives:
    """The causal filter of `CausalDifferentiator` over whole arrays q [N, n] (rad) at t [N] (s), per episode.

    Equal, sample by sample, to a fresh `CausalDifferentiator` fed each episode in order (scipy.signal.sosfilt
    with the same rest start). Time stamps must be uniform within MAX_STREAM_JITTER, as for the stream.
    """
    t = np.asarray(t, dtype=float)
    q = np.asarray(q, dtype=float)
    if t.ndim != 1 or q.ndim != 2 or q.shape[0] != t.shape[0]:
        raise DerivativeError("q", f"expected t [N] and q [N, n], got {t.shape} and {q.shape}")
    ep = np.zeros(t.shape[0], dtype=np.int64) if episode is None else np.asarray(episode)
    rate = float(rate_hz) if rate_hz is not None else sample_rate_hz(t, ep)
    sos, info = _causal_design(rate, cutoff_hz)
    h = 1.0 / rate
    zi = signal.sosfilt_zi(sos)
    qd, qdd = np.empty_like(q), np.empty_like(q)
    for start, stop in _episode_blocks(ep):
        steps = np.diff(t[start:stop])
        bad = np.flatnonzero(np.abs(steps - h) > MAX_STREAM_JITTER * h)
        if bad.size:
            row = start + int(bad[0]) + 1
            raise DerivativeError("t", f"step of {steps[bad[0]]:.6g} s before row {row} in episode {int(ep[start])},"
                                       f" the filter runs at {rate:.6g} Hz ({h:.6g} s per sample)")
        x = q[start:stop]
        y, _ = signal.sosfilt(sos, x, axis=0, zi=zi[:, :, None] * x[0])
        yy = np.concatenate([x[:1], x[:1], y])
        qd[start:stop] = (yy[2:] - yy[:-2]) / (2.0 * h)
        qdd[start:stop] = (yy[2:] - 2.0 * yy[1:-1] + yy[:-2]) / (h * h)
    return Derivatives(qd=qd, qdd=qdd, info=info)


# -----------------------------------------------------------------------------------------------------------
# Error statement


def _operator(info: DerivationInfo, w: np.ndarray, channel: str) -> np.ndarray:
    """Frequency response G(w) [len(w)] of q -> derived channel, w in rad/sample (complex, units 1/s^k)."""
    h = 1.0 / info.rate_hz
    sos = signal.butter(info.order, info.cutoff_hz, btype="low", fs=info.rate_hz, output="sos")
    _, H = signal.sosfreqz(sos, worN=w)
    z = np.exp(-1j * w)
    if info.method == OFFLINE_METHOD:
        H = np.abs(H) ** 2
        D = 1j * np.sin(w) / h if channel == "qd" else -(2.0 - 2.0 * np.cos(w)) / (h * h)
    elif info.method == CAUSAL_METHOD:
        D = (1.0 - z**2) / (2.0 * h) if channel == "qd" else (1.0 - z) ** 2 / (h * h)
    else:
        raise DerivativeError(channel, f"unknown derivation method {info.method!r}")
    return H * D


def noise_gain(info: DerivationInfo, channel: str = "qdd") -> float:
    """Std of the derived channel per unit std of white position noise: sqrt((1/pi) ∫_0^pi |G(w)|² dw), 1/s^k."""
    if channel not in CHANNELS:
        raise DerivativeError(channel, f"choose among {', '.join(CHANNELS)}")
    w = np.linspace(0.0, np.pi, 1 << 15)
    return float(np.sqrt(np.trapezoid(np.abs(_operator(info, w, channel)) ** 2, w) / np.pi))


def expected_error(info: DerivationInfo, noise_std: float, frequencies_hz: Sequence[float] = (),
                   amplitudes: Sequence[float] = (), channel: str = "qdd") -> ExpectedError:
    """Expected rms error of a derived channel for q = Σ A_i sin(2 pi f_i t + phi_i) + white noise of std noise_std.

    noise_rms = noise_std × noise_gain(info, channel); bias_rms = sqrt(Σ (A_i e_i)² / 2) with
    e_i = |G(2 pi f_i h) - (j 2 pi f_i)^k exp(-j 2 pi f_i delay_s)| (k = 1 for qd, 2 for qdd): the filter's
    attenuation and the differences' error at each frequency, measured against the true derivative delayed by
    the stated delay. Holds away from the episode ends (farther than info.edge_s) and for distinct frequencies.
    Amplitudes in rad (m); the result in rad/s or rad/s² (m/s, m/s²). For an encoder, noise_std =
    quantization_noise_std(resolution).
    """
    if channel not in CHANNELS:
        raise DerivativeError(channel, f"choose among {', '.join(CHANNELS)}")
    f = np.asarray(frequencies_hz, dtype=float).reshape(-1)
    amp = np.asarray(amplitudes, dtype=float).reshape(-1)
    if f.shape != amp.shape:
        raise DerivativeError("q", f"{f.size} frequencies but {amp.size} amplitudes: give one amplitude each")
    if np.any(f < 0) or np.any(f >= info.rate_hz / 2):
        raise DerivativeError("q", f"frequencies must lie in [0, {info.rate_hz / 2:.6g}) Hz (the Nyquist band)")
    bias = 0.0
    if f.size:
        k = 1 if channel == "qd" else 2
        omega = 2.0 * np.pi * f
        G = _operator(info, omega / info.rate_hz, channel)
        ideal = (1j * omega) ** k * np.exp(-1j * omega * info.delay_s)
        bias = float(np.sqrt(np.sum((amp * np.abs(G - ideal)) ** 2) / 2.0))
    return ExpectedError(noise_rms=float(noise_std) * noise_gain(info, channel), bias_rms=bias)
