"""A drop of the nonlinear (multibody) plant fitted with the linear model: the fit says it does
not explain the data (residuals, reduced chi-square, a warning) and gives the best linear
equivalent; no crash, no silent garbage."""
import json
import math

import pytest

from bench import cli_identify
from sim_plant.rig import load_rig

from identify_logs import TRUTH, make_log


@pytest.fixture(scope="module")
def nonlinear_log(tmp_path_factory):
    root = tmp_path_factory.mktemp("identify_nl")
    return make_log(root, "nl", "passive", "semi-active", model="nonlinear"), root


def test_nonlinear_log_gets_the_best_linear_equivalent_and_says_so(nonlinear_log, tmp_path,
                                                                   capsys):
    log, root = nonlinear_log
    out = tmp_path / "lin.yaml"
    rc = cli_identify.main([str(log), "--rig", str(load_rig(None).source), "--json",
                            "--out", str(out)])
    cap = capsys.readouterr()
    assert rc == 0
    rep = json.loads(cap.out)
    fit = rep["fit"]
    # residuals reported, far above the sensor noise: the warning names the mismatch
    assert fit["reduced_chi2"] > 10
    assert any("best linear equivalent" in w and "nonlinear" in w for w in fit["warnings"])
    assert "best linear equivalent" in cap.err
    for v in list(rep["parameters"].values()) + list(rep["stderr"].values()):
        assert v is not None and math.isfinite(v) and v > 0
    # still a better linear model than the start rig on every channel, and a physical one
    for k, v in fit["nrmse"].items():
        assert v < fit["nrmse_start"][k], k
    p = rep["parameters"]
    # what the multibody model shares with the linear one comes out near its value
    assert abs(p["upper.f_q"] / TRUTH["f_q"] - 1) < 0.02
    assert 0.1 < p["valve.base_xi_compression"] < 1.5 and 0.1 < p["valve.base_xi_extension"] < 1.5
    assert "reduced chi-square" in out.read_text() and load_rig(out).ks == pytest.approx(
        p["suspension.ks"], rel=1e-5)
