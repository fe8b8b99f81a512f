"""The command delay in the identification's replay: a lockstep log whose plant applied each
valve command 0.3 ms after its sample (plant.command_delay_s) is the known answer; its own delay
is read from the log, and with the log's delay hidden (as a real-time log's is) the fit finds it."""
import json

import pytest

from bench import cli_identify
from bench.identify import greybox, procedure
from bench.identify.logdata import load_drop_log
from sim_plant.rig import load_rig

from identify_logs import TRUTH, make_log

DELAY = 0.0003  # substep 3 of 10 at 1 kHz


@pytest.fixture(scope="module")
def delayed(tmp_path_factory):
    root = tmp_path_factory.mktemp("delay")
    return str(make_log(root, "pid", "pid-mq", "semi-active", command_delay_s=DELAY)), \
        load_rig(root / "truth.yaml")


def test_the_replay_with_the_logs_delay_is_the_log_to_the_noise(delayed):
    path, truth = delayed
    lg = load_drop_log(path)
    assert lg.command_delay_s == DELAY
    tg = greybox.target(lg, truth_impact(lg, truth))

    def chi2(d):
        sim = greybox.simulate(truth, lg, delay_s=d)
        r = [((sim[k][tg.sel] - lg.channels[k][tg.sel]) / tg.sigma[k]) for k in greybox.CHANNELS]
        return sum(float((x * x).sum()) for x in r) / sum(x.size for x in r)
    # the truth rig replayed: at the log's delay the residuals are the sensors' noise alone
    # (quantisation floors some sigmas, hence under 1); at 0 they are not
    assert chi2(DELAY) < 1.2
    assert chi2(0.0) > 1.5 * chi2(DELAY)


def truth_impact(lg, truth):
    from bench.identify.modal import model_free
    return model_free(lg, truth)["impact"]["time_s"]


def _hide_delays(monkeypatch):
    """The logs' own delays hidden: what a real-time log gives."""
    real = procedure.read_logs

    def as_real_time(paths):
        logs = real(paths)
        for lg in logs:
            lg.command_delay_s = None
        return logs
    monkeypatch.setattr(procedure, "read_logs", as_real_time)


def test_a_hidden_delay_is_fitted_to_its_substep(delayed, monkeypatch):
    path, truth = delayed
    _hide_delays(monkeypatch)
    idn = procedure.identify([path], load_rig())
    assert idn.delay_source == ["fitted"]
    assert idn.delays[0] == pytest.approx(DELAY)
    chi = [c for _, c in idn.delay_trials]
    # tried upwards from 0: falling to the known delay, rising after it
    assert [d for d, _ in idn.delay_trials] == pytest.approx([j * 1e-4 for j in range(5)])
    assert chi[0] > chi[1] > chi[2] > chi[3] < chi[4]
    assert idn.fit.reduced_chi2 == chi[3] < 1.3
    assert abs(idn.fit.values["upper.f_q"] / TRUTH["f_q"] - 1) < 0.002
    assert idn.fit.fits == 5  # its simulations and seconds are the five fits'
    # a delay given is applied on the replay's grid (run_drop: from the substep that holds it)
    given = procedure.identify([path], load_rig(), command_delay_s=0.00039)
    assert given.delay_source == ["given"] and given.delays == [pytest.approx(DELAY)]
    assert given.fit.reduced_chi2 == pytest.approx(chi[3]) and given.fit.fits == 1


def test_a_delay_is_given_only_to_real_time_logs_with_commands(delayed, tmp_path):
    path, truth = delayed
    # a lockstep log keeps its own, and the operator is told the given one went unused
    idn = procedure.identify([path], load_rig(), command_delay_s=0.0001)
    assert idn.delays == [DELAY] and idn.delay_source == ["log"]
    assert any(w.startswith("--command-delay: no real-time log with valve commands")
               for w in idn.warnings)


def test_the_cli_reports_the_delay_it_used(delayed, capsys):
    path, truth = delayed
    rig = str(load_rig().source)
    assert cli_identify.main([path, "--rig", rig, "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["fit"]["command_delays"] == [{"log": path, "delay_s": DELAY, "source": "log"}]
    assert rep["fit"]["command_delay_trials"] == []
    assert cli_identify.main([path, "--rig", rig]) == 0
    out = capsys.readouterr().out
    assert "command delay (sample -> its command acting): the lockstep logs' own (0.3 ms)" in out


@pytest.mark.parametrize("arg, needle", [
    ("-0.1", "argument --command-delay: must be a finite number of seconds >= 0, got -0.1"),
    ("x", "argument --command-delay: not a number of seconds: 'x'"),
    ("nan", "argument --command-delay: must be a finite number of seconds >= 0, got nan"),
    ("0.005", "--command-delay 0.005 s: not under the logs' sample period (1 ms)"),
])
def test_a_bad_command_delay_is_one_line(delayed, capsys, arg, needle):
    path, _ = delayed
    assert cli_identify.main([path, "--rig", str(load_rig().source),
                              "--command-delay", arg]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and needle in err, err


def test_a_log_without_commands_has_no_delay_to_fit(tmp_path, monkeypatch):
    # the passive law on the active actuator sends no command: two identical fits were run and
    # a "fitted" delay reported for it
    path = str(make_log(tmp_path, "pas", "passive", "active", duration=0.8))
    _hide_delays(monkeypatch)
    idn = procedure.identify([path], load_rig())
    assert idn.delay_source == ["none"] and idn.delays == [0.0]
    assert idn.delay_trials == [] and idn.fit.fits == 1
