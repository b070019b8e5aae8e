"""Block significance: the paired t, Wilcoxon's signed-rank z, and the larger of the two for concentrated gains."""

from __future__ import annotations

import numpy as np

from service.diagnosis.blocks import paired_t, significance, wilcoxon_z


def test_wilcoxon_z_matches_the_normal_approximation_by_hand():
    d = np.array([1.0, -2.0, 3.0, 4.0, 5.0])  # ranks 1..5, W+ = 1 + 3 + 4 + 5 = 13, mu = 7.5, sd = sqrt(13.75)
    assert np.isclose(wilcoxon_z(d), (13 - 7.5) / np.sqrt(13.75))
    assert wilcoxon_z(np.zeros(10)) == 0.0  # zeros drop out


def test_paired_t_and_its_edge_cases():
    d = np.array([1.0, 2.0, 3.0, 4.0])
    assert np.isclose(paired_t(d), 2.5 / (np.std(d, ddof=1) / 2.0))
    assert paired_t(np.full(5, 2.0)) == np.inf
    assert paired_t(np.zeros(5)) == 0.0
    assert paired_t(np.array([3.0])) == 0.0


def test_a_gain_in_the_first_blocks_is_significant_by_wilcoxon_though_not_by_t():
    d = np.empty(40)
    d[:12] = 50.0 * 0.5 ** np.arange(12)  # a warm-up: large gains in the first blocks, halving from one to the next
    d[12::2], d[13::2] = 0.01, -0.01  # nothing in the others
    assert paired_t(d) < 2.0  # the spread of the gains widens the t statistic's standard error
    assert wilcoxon_z(d) > 2.5
    assert significance(d) == wilcoxon_z(d)
    assert significance(np.random.default_rng(0).normal(0.0, 1.0, 40)) < 2.0  # no gain: neither says so
