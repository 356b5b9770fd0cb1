"""summary.max_error: a diverged run compares equal to a diverged reference, and a NaN is never skipped."""

import numpy as np

from haptic_coop.orchestrator.report.summary import max_error


def test_equal_non_finite_values_count_zero():
    a = np.array([[0.5, np.inf, np.nan]])
    assert max_error(a, a.copy()) == 0.0


def test_a_nan_against_a_number_is_an_infinite_error():
    assert max_error(np.array([[np.nan, 1.0]]), np.array([[0.0, 1.0]])) == np.inf
    assert max_error(np.array([[np.inf]]), np.array([[-np.inf]])) == np.inf


def test_only_recorded_entries_count():
    run = np.array([[0.0, 1.0], [0.0, np.nan]])  # the second peer's last row never arrived
    ref = np.array([[0.0, 1.25], [0.0, 2.0]])
    recorded = np.array([[True, True], [True, False]])
    assert max_error(run, ref, recorded) == 0.25
    assert max_error(run, ref, np.zeros_like(recorded)) is None
