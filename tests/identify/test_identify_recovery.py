"""bench-identify recovers a rig whose stiffness and damping differ from the start rig by 20-40 %,
from lockstep drops with the default noisy sensors (passive and controlled, both actuators)."""
import json
import math

import numpy as np
import pytest

from bench import cli_identify
from bench.identify import greybox
from bench.identify.logdata import load_drop_log
from bench.identify.modal import impact, log_decrement, ringing, static_stroke, upper_on_base
from bench.replay import load_run
from sim_plant.models import contact_state_matrix
from sim_plant.rig import load_rig

from identify_logs import DROPS, TRUTH, make_log

START = None  # the packaged default rig


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    root = tmp_path_factory.mktemp("identify")
    # passive and pid-mq on the semi-active rig, smc on the active actuator (the benchmark's set)
    out = {d[0]: make_log(root, *d) for d in DROPS}
    return {**out, "truth": load_rig(root / "truth.yaml")}


@pytest.fixture(scope="module")
def fitted(logs, tmp_path_factory):
    d = tmp_path_factory.mktemp("fitted")
    out, png = d / "fitted.yaml", d / "val.png"
    paths = [str(logs[k]) for k in ("passive", "pid", "active")]
    import contextlib
    import io
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = cli_identify.main(paths + ["--rig", str(load_rig(START).source), "--json",
                                        "--out", str(out), "--plot", str(png)])
    assert rc == 0
    return json.loads(buf.getvalue()), out, png


def test_json_has_the_issues_shape(fitted):
    rep, _, _ = fitted
    assert set(rep) == {"parameters", "stderr", "correlated", "model_free", "fit"}
    assert set(rep["parameters"]) == set(rep["stderr"]) == {
        "upper.f_q", "upper.xi", "suspension.ks", "valve.base_xi_compression",
        "valve.base_xi_extension", "suspension.xi_compression", "suspension.xi_extension",
        "tire.kp"}
    assert set(rep["fit"]["nrmse"]) == {"acc_mq", "acc_ms", "acc_mns", "force", "stroke"}
    assert isinstance(rep["fit"]["first_peak_error"], float)
    assert rep["correlated"] == []  # this drop set tells every parameter apart
    assert len(rep["model_free"]) == 3


def test_recovers_the_rig_within_the_issues_tolerances(fitted):
    p = fitted[0]["parameters"]
    assert abs(p["upper.f_q"] / TRUTH["f_q"] - 1) < 0.01
    assert abs(p["upper.xi"] - TRUTH["xi_q"]) < 0.005
    for key, true in (("suspension.ks", TRUTH["ks"]),
                      ("valve.base_xi_compression", TRUTH["base_xi_compression"]),
                      ("valve.base_xi_extension", TRUTH["base_xi_extension"]),
                      ("suspension.xi_compression", TRUTH["xi_compression"]),
                      ("suspension.xi_extension", TRUTH["xi_extension"])):
        assert abs(p[key] / true - 1) < 0.05, key
    assert abs(p["tire.kp"] / TRUTH["kp"] - 1) < 0.10


def test_stderr_is_consistent_with_the_actual_error(fitted):
    """The Jacobian's standard errors are error bars, not decoration: every fitted value lies
    within a few of them of the truth (noise-weighted residuals, reduced chi-square ~1)."""
    rep = fitted[0]
    truth = {"upper.f_q": TRUTH["f_q"], "upper.xi": TRUTH["xi_q"], "suspension.ks": TRUTH["ks"],
             "valve.base_xi_compression": TRUTH["base_xi_compression"],
             "valve.base_xi_extension": TRUTH["base_xi_extension"],
             "suspension.xi_compression": TRUTH["xi_compression"],
             "suspension.xi_extension": TRUTH["xi_extension"], "tire.kp": TRUTH["kp"]}
    assert 0.8 < rep["fit"]["reduced_chi2"] < 1.3
    for k, v in rep["parameters"].items():
        assert rep["stderr"][k] > 0
        assert abs(v - truth[k]) < 8 * rep["stderr"][k] + 1e-4 * truth[k], k


def test_fitted_rig_predicts_each_logs_first_peak_within_2_percent(fitted, logs):
    rep, out, _ = fitted
    rows = rep["fit"]["logs"]
    assert len(rows) == 3
    for row in rows:
        # the measured peak as bench-run's own metrics compute it (bench.replay), not ours
        measured = load_run(row["log"]).metrics["first_peak_mq_mps2"]
        assert abs(row["first_peak_predicted_mps2"] / measured - 1) < 0.02, row["log"]
    assert abs(rep["fit"]["first_peak_error"]) < 0.02
    for k, v in rep["fit"]["nrmse"].items():
        assert v < 0.5 * rep["fit"]["nrmse_start"][k], k


def test_fitted_rig_file_is_a_rig_the_tools_accept(fitted, logs, capsys):
    from bench import cli_sim
    from bench.faults import check_rig
    rep, out, png = fitted
    text = out.read_text()
    assert text.startswith("# Fitted by bench-identify")
    assert str(logs["passive"]) in text and "NRMSE" in text
    rig, start = load_rig(out), load_rig(START)
    check_rig(rig)  # what bench-run refuses
    assert (rig.mq, rig.ms, rig.mns) == (start.mq, start.ms, start.mns)
    assert rig.valve.i_sat_mA == start.valve.i_sat_mA and rig.sensors == start.sensors
    assert math.isclose(rig.f_q, rep["parameters"]["upper.f_q"], rel_tol=1e-5)
    assert math.isclose(rig.valve.base_xi_extension,
                        rep["parameters"]["valve.base_xi_extension"], rel_tol=1e-5)
    capsys.readouterr()
    assert cli_sim.main(["--drop", "0.4", "--rig", str(out), "--integrator", "rk4",
                         "--duration", "0.6", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["first_peak_mq_mps2"] > 0
    assert png.stat().st_size > 10_000


def test_model_free_estimates_against_known_answers(logs):
    """Each model-free estimate against an independent answer: free fall, the truth rig's
    upper system, its static deflection, the eigenvalues of its linearised contact model."""
    truth = logs["truth"]
    lg = load_drop_log(str(logs["passive"]))
    ch = lg.channels
    imp = impact(lg.t, ch["acc_mns"], truth.g, 0.4)
    assert abs(imp["time_s"] - math.sqrt(2 * 0.4 / truth.g)) < 1e-4  # a tenth of a sample
    assert abs(imp["speed_mps"] / math.sqrt(2 * truth.g * 0.4) - 1) < 0.003
    base = upper_on_base(lg.t, ch["acc_mq"], ch["acc_ms"], imp["time_s"], 10.0, truth.g)
    assert abs(base["f_q_hz"] / TRUTH["f_q"] - 1) < 0.005
    assert abs(base["xi"] - TRUTH["xi_q"]) < 0.002
    st = static_stroke(lg.t, ch["stroke"], truth.mq + truth.ms, truth.g)
    assert st["settled"]
    assert abs(st["static_stroke_m"] / ((truth.mq + truth.ms) * truth.g / truth.ks) - 1) < 0.02
    # the ringing is the coupled upper mode: between its frequencies at the two damper rates
    ring = ringing(lg.t, ch["acc_mq"], imp["time_s"])
    freqs = []
    for xi in (TRUTH["base_xi_compression"], TRUTH["base_xi_extension"]):
        ev = np.linalg.eigvals(contact_state_matrix(truth, xi))
        up = [abs(e) / (2 * math.pi) for e in ev if e.imag > 0 and 6 < abs(e) / 2 / math.pi < 15]
        freqs.append(up[0])
    assert min(freqs) * 0.97 < ring["frequency_hz"] < max(freqs) * 1.03


def test_ringing_and_log_decrement_on_a_known_damped_sinusoid():
    rng = np.random.default_rng(3)
    t = np.arange(0, 1.2, 1e-3)
    f, zeta, ti = 8.0, 0.04, 0.2
    w = 2 * math.pi * f
    tt = np.clip(t - ti, 0, None)
    y = 30 * np.exp(-zeta * w * tt) * np.sin(w * math.sqrt(1 - zeta ** 2) * tt)
    y = y + rng.normal(0, 0.05, t.size)
    r = ringing(t, y, ti)
    assert abs(r["frequency_hz"] - f) < 4 * r["frequency_se_hz"] + 1e-3
    assert abs(r["damping_ratio"] - zeta) < 4 * r["damping_ratio_se"] + 1e-4
    assert abs(r["log_decrement_damping_ratio"] - zeta) < 0.002
    clean = log_decrement(tt[t >= ti], y[t >= ti] * 0 + 30 * np.exp(-zeta * w * tt[t >= ti])
                          * np.cos(w * math.sqrt(1 - zeta ** 2) * tt[t >= ti]), f)
    assert clean["log_decrement"] == pytest.approx(2 * math.pi * zeta / math.sqrt(1 - zeta ** 2),
                                                   rel=2e-3)


def test_covariance_matches_curve_fit_and_names_collinear_pairs():
    from scipy.optimize import curve_fit
    rng = np.random.default_rng(1)
    x = np.linspace(0, 1, 200)
    y = 2 + 3 * x + rng.normal(0, 0.1, x.size)
    J = np.column_stack([np.ones_like(x), x])
    p = np.linalg.lstsq(J, y, rcond=None)[0]
    cov, corr, chi2 = greybox.covariance(J, J @ p - y)
    _, pcov = curve_fit(lambda x, a, b: a + b * x, x, y)
    assert np.allclose(cov, pcov, rtol=1e-6)
    J2 = np.column_stack([x, 2 * x + 1e-4 * rng.normal(size=x.size), np.ones_like(x)])
    _, corr2, _ = greybox.covariance(J2, rng.normal(0, 1, x.size))
    assert abs(corr2[0, 1]) > 0.95


def test_free_subset_fits_only_those_and_copies_the_rest(logs, tmp_path, capsys):
    # the passive drop: the law's gains change a controlled drop, and with the other parameters
    # held at the start rig f_q carries that drop's misfit (0.6-1.2 % with pid-mq's gains)
    out = tmp_path / "f.yaml"
    # (--free twice: both; the second used to replace the first)
    rc = cli_identify.main([str(logs["passive"]), "--rig", str(load_rig(START).source),
                            "--free", "upper.f_q", "--free", "upper.xi", "--json", "--out",
                            str(out)])
    assert rc == 0
    rep = json.loads(capsys.readouterr().out)
    assert set(rep["parameters"]) == {"upper.f_q", "upper.xi"}
    assert abs(rep["parameters"]["upper.f_q"] / TRUTH["f_q"] - 1) < 0.01
    rig, start = load_rig(out), load_rig(START)
    assert (rig.ks, rig.kp, rig.valve.base_xi_compression) == (
        start.ks, start.kp, start.valve.base_xi_compression)


@pytest.mark.parametrize("which", ["pid", "active"])
def test_commands_from_frames_and_from_the_controller_topic_agree(logs, which):
    """A log without raw frames falls back to /controller (the law's command while it drove the
    valve): the same commands, to the frame's resolution (0.05 mA, 0.625 N: half of it either
    way; the topic's are floats)."""
    a = load_drop_log(str(logs[which])).commands
    b = load_drop_log(str(logs[which]), frames=False).commands
    assert len(a) == len(b) and sum(c.enable for c in a) > 100
    for x, y in zip(a, b):
        assert x.enable == y.enable
        assert abs(x.current_mA - y.current_mA) <= 0.025 + 1e-9
        assert abs(x.force_N - y.force_N) <= 0.3125 + 1e-9


def test_fit_names_a_pair_the_data_cannot_tell_apart(logs, monkeypatch):
    """Two parameters that act only through their product (f_q and a gain on kq): the fit must
    name the pair, not return two confident values."""
    gain = (lambda r: 1.0, lambda r, v: __import__("dataclasses").replace(r, kq=r.kq * v))
    monkeypatch.setitem(greybox.PARAMS, "upper.kq_gain", gain)
    lg = load_drop_log(str(logs["passive"]))  # no law: see the free-subset test
    start = load_rig(START)
    ti = impact(lg.t, lg.channels["acc_mns"], start.g, lg.drop_height)["time_s"]
    names = ["upper.f_q", "upper.kq_gain", "upper.xi"]
    res = greybox.fit([lg], start, names, {"upper.f_q": 8.9, "upper.kq_gain": 1.0,
                                            "upper.xi": TRUTH["xi_q"]}, [ti], max_nfev=30)
    pairs = {tuple(sorted(p[:2])) for p in res.correlated}
    assert ("upper.f_q", "upper.kq_gain") in pairs
    # what the data do tell: the product, i.e. the frequency they make together
    f_eff = res.values["upper.f_q"] * math.sqrt(res.values["upper.kq_gain"])
    assert abs(f_eff / TRUTH["f_q"] - 1) < 0.01
