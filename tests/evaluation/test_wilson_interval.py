"""The Wilson score interval that the sweep report and the oracle agreement table print."""

import pytest
from scipy import stats

from lbdrake.evaluation.report import summarize, wilson_interval


@pytest.mark.parametrize("n", [1, 7, 238, 260, 1000])
def test_the_ends_at_none_and_all_are_exact(n):
    z = 1.96
    # k = 0: [0, z^2 / (n + z^2)]; k = n: [n / (n + z^2), 1] (the score equation solved by hand).
    lo, hi = wilson_interval(0, n)
    assert lo == 0.0 and hi == pytest.approx(z * z / (n + z * z), rel=1e-12)
    lo, hi = wilson_interval(n, n)
    assert hi == 1.0 and lo == pytest.approx(n / (n + z * z), rel=1e-12)


@pytest.mark.parametrize("k, n", [(1, 7), (76, 260), (82, 260), (993, 1000), (500, 1000)])
def test_it_is_scipys_wilson_interval(k, n):
    z = stats.norm.ppf(0.975)
    want = stats.binomtest(k, n).proportion_ci(0.95, method="wilson")
    assert wilson_interval(k, n, z) == pytest.approx((want.low, want.high), rel=1e-12)


def test_a_policy_without_collisions_has_its_rate_inside_its_interval():
    # 0 in 238 left a lower end of 1.7e-18 before the ends were made exact: a rate of exactly 0
    # then lay outside its own interval, and the agreement table said so.
    rows = [dict(policy="p", status="ok", collision="false", stopped="true", min_gap_m="1.0", response_time_s="")] * 238
    (row,) = summarize(rows)
    assert row["ci_lo"] == 0.0 <= row["collision_rate"] <= row["ci_hi"]
