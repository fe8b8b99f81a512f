"""Impact detector: stroke sign with threshold, hysteresis, debounce, latch; accelerometer fallback."""
import numpy as np
import pytest

from controller.impact import ImpactDetector

T = 1e-3
G = 9.81


def _landing(n=400, t_land=0.2856, v=2.8, noise=0.0, seed=0, acc_mns=None):
    """Stroke of a landing: 0 in free fall, then grows ~ v^2-ish after contact; mns accel jumps."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * T
    tau = np.clip(t - t_land, 0.0, None)
    stroke = 0.5 * 400.0 * tau ** 2 + noise * rng.standard_normal(n)  # relative decel ~400 m/s^2
    acc = np.where(t >= t_land, 300.0, 0.0) if acc_mns is None else acc_mns
    return t, stroke, acc


def _run(det, t, stroke, acc, valid=None):
    det.release(0.0)
    for k in range(len(t)):
        ok = True if valid is None else valid[k]
        if det.step(float(t[k]), float(stroke[k]), float(acc[k]), ok):
            return k
    return None


def test_clean_landing_detected_from_stroke_with_the_first_sample_time():
    det = ImpactDetector(threshold_m=5e-4, hysteresis_m=2.5e-4, debounce=2)
    t, s, a = _landing()
    k = _run(det, t, s, a)
    first_above = int(np.argmax(s > 5e-4))
    assert k == first_above + 1
    assert det.t_impact == t[first_above]
    assert det.source == "stroke" and not det.fallback
    assert det.t_impact - 0.2856 < 0.003  # within a few ms of the true contact


def test_noise_spikes_before_impact_do_not_trigger():
    det = ImpactDetector(threshold_m=5e-4, hysteresis_m=2.5e-4, debounce=3)
    t = np.arange(300) * T
    s = np.zeros(300)
    s[50] = s[120] = 2e-3          # isolated spikes, shorter than the debounce
    s[200:202] = 1e-3              # two in a row, still shorter than 3
    assert _run(det, t, s, np.zeros(300)) is None
    assert not det.detected


def test_noisy_stroke_near_threshold_with_hysteresis_still_detects_once():
    # noise of the order of the hysteresis makes the stroke chatter across the threshold at
    # landing; the hysteresis band keeps the debounce run alive
    det = ImpactDetector(threshold_m=5e-4, hysteresis_m=4e-4, debounce=4)
    t = np.arange(400) * T
    s = np.where(t > 0.2, 6e-4, 0.0)
    s[np.arange(400) % 2 == 1] -= np.where(t > 0.2, 2e-4, 0.0)[np.arange(400) % 2 == 1]
    # alternating 6e-4 / 4e-4: only every other sample is above the threshold
    k = _run(det, t, s, np.zeros(400))
    assert k is not None and det.source == "stroke"
    # without hysteresis the run restarts on every sample below and never reaches 4
    det2 = ImpactDetector(threshold_m=5e-4, hysteresis_m=0.0, debounce=4)
    assert _run(det2, t, s, np.zeros(400)) is None


def test_latched_after_detection_bounce_on_stroke_changes_nothing():
    det = ImpactDetector()
    t, s, a = _landing()
    _run(det, t, s, a)
    t_imp = det.t_impact
    for j in range(50):  # the stroke drops back to zero (a bounce / signal dropout)
        assert det.step(0.4 + j * T, 0.0, 0.0)
    assert det.t_impact == t_imp and det.detected
    det.reset()
    assert not det.detected and not det.armed


def test_not_armed_before_release():
    det = ImpactDetector()
    for j in range(20):
        assert not det.step(j * T, 0.01, 100.0)
    assert not det.detected


def test_missed_sign_change_falls_back_on_the_accelerometer_and_flags_it():
    det = ImpactDetector(acc_threshold_mps2=3 * G, acc_fallback_delay_s=0.015)
    t, _, a = _landing()
    stuck = np.zeros_like(t)  # the LVDT never shows the compression
    k = _run(det, t, stuck, a)
    assert k is not None
    assert det.fallback and det.source == "accelerometer"
    assert abs(det.t_impact - t[int(np.argmax(a > 3 * G))]) < 1e-12
    assert t[k] - det.t_impact >= 0.015 - 1e-12


def test_invalid_stroke_samples_are_skipped_and_the_fallback_covers_them():
    det = ImpactDetector()
    t, s, a = _landing()
    valid = np.zeros(len(t), dtype=bool)  # every stroke sample flagged bad
    _run(det, t, s, a, valid)
    assert det.detected and det.fallback
    det2 = ImpactDetector()
    s_nan = s.copy()
    s_nan[::2] = np.nan
    _run(det2, t, s_nan, np.zeros(len(t)))
    assert det2.detected and det2.source == "stroke"


def test_free_fall_accelerometer_noise_does_not_trigger_the_fallback():
    det = ImpactDetector(acc_threshold_mps2=3 * G)
    rng = np.random.default_rng(1)
    t = np.arange(280) * T
    a = 0.5 * rng.standard_normal(280)
    a[100:105] = 40.0  # a 5 ms knock, shorter than the fallback delay
    assert _run(det, t, np.zeros(280), a) is None


@pytest.mark.parametrize("kw", [{"threshold_m": 0.0}, {"hysteresis_m": 1.0},
                                {"debounce": 0}, {"debounce": 1.5}])
def test_bad_parameters_rejected(kw):
    with pytest.raises(ValueError, match="impact"):
        ImpactDetector(**kw)
