"""The simulated controller's replay: one row per cycle at the recording's rate, and the free/contact split."""

import numpy as np

from clients.sim import ControllerRun, SimulatedController


class _Adapter:
    rate = 1000.0
    period = 1e-3


class _Recording:
    def __init__(self, n: int, rate: float):
        self.n_samples = n
        self.t = np.arange(n) / rate
        self.wrench = np.zeros((n, 6))


def test_replay_at_the_recording_rate_visits_every_row_once():
    ctl = SimulatedController(_Adapter(), _Recording(10_000, 1000.0), start_s=0.8)
    rows = np.array([ctl.row_at(k * _Adapter.period) for k in range(9_999)])
    steps = np.diff(rows)
    assert set(np.unique(steps).tolist()) <= {1, -9_999}  # the next row each cycle; one wrap to the start
    assert rows[0] == 800


def test_summary_splits_free_motion_from_contact():
    n = 6
    truth = np.zeros((n, 6))
    truth[3:, 2] = 10.0  # three contact cycles
    est = truth.copy()
    est[:3, 2] = [1.0, -1.0, 1.0]  # free motion: 1 N error on f_z
    est[3:, 0] = 2.0  # contact: 2 N error on f_x
    run = ControllerRun(1000.0, np.arange(n) * 1e-3, np.arange(n), est, truth, np.zeros(n, dtype=np.int8),
                        np.zeros(n), ["none"] * n, np.zeros(n, dtype=bool), np.zeros(n), np.zeros(n), np.zeros(n))
    s = run.summary()
    assert s["answered_free"] == 3 and s["answered_contact"] == 3
    np.testing.assert_allclose(s["rmse_free"], [0, 0, 1, 0, 0, 0])
    np.testing.assert_allclose(s["rmse_contact"], [2, 0, 0, 0, 0, 0])
