"""The recovery metric of ``metacal bench estimators`` (time back within 2x the clean error)."""

import numpy as np

from metacal.bench import estimators as be
from metacal.symbolic.estimators import Estimator
from metacal.symbolic.gains import DEFAULT_GAINS
from metacal.symbolic.params import preset

DT = 0.02


def test_recovery_time_known_answer():
    T, k_end = 400, 100
    clean = np.full(T, 0.1)
    err = clean.copy()
    err[k_end:k_end + 60] = 5.0          # 60 samples of large error after the event
    # the windowed RMS is back within 2 x 0.1 once the window has left the bad samples
    assert be.recovery_time(err, clean, k_end, DT) == (60 + be.WINDOW - 1) * DT
    assert be.recovery_time(clean, clean, k_end, DT) == 0.0
    err[-1] = 5.0                        # still bad at the end: never recovered
    assert be.recovery_time(err, clean, k_end, DT) is None
    assert be.recovery_time(np.full(T, 0.21), clean, k_end, DT) is None    # just above 2x
    assert be.recovery_time(np.full(T, 0.19), clean, k_end, DT) == 0.0     # just below
    err = np.full(T, 0.035)              # within 2 x the floor although 3.5 x the clean error
    assert be.recovery_time(err, np.full(T, 0.01), k_end, DT) == 0.0
    err[k_end + 10] = np.nan             # a non-finite error counts as not recovered
    assert be.recovery_time(err, clean, k_end, DT) == (10 + be.WINDOW) * DT


def test_recovery_metrics_of_a_spike():
    """A 1e6 N thrust sample is rejected by the estimator's input guard (no excursion, recovery
    at once; without the guard its peak error is > 10x the clean RMSE), and no event leaves
    the estimate non-finite."""
    params = preset("paper")
    log = be.recovery_log(params)
    r = be.recovery_metrics(Estimator("do", params, DEFAULT_GAINS, "imu"), params, log)
    assert r["spike"]["peak_error"] < 3 * r["clean_rmse"]
    assert r["spike"]["recovery_s"] == 0.0
    for ev in be.EVENTS:
        assert np.isfinite(r[ev]["peak_error"])
