"""Offline closed-loop drops are bit for bit what they were: fingerprints (sha256 of every trace,
every command, every internals value and the metrics) recorded from real runs, and the first peaks
of the bench-perf gain sweep (0.25..2 x the default pid-mq kp).

Any change to the plant, the sensor model, the control stack or run_drop that alters a single bit
of a result fails here (the loop and bench-replay rely on ControlStack.step being deterministic
and identical). The cases run the gains of controller/defaults.yaml: a deliberate change of them
(or of the physics) is recorded anew by running `_fingerprint` on each case and the sweep's
`sweep_drop`, and checked first against an independent figure: the seed-0, 0.4 m, nominal-ms row
of `bench-tune check --law L --actuator A` (10 substeps) is within 0.005 m/s^2 of the 2-substep
peak of each default-gain case here (estimator, orifice valve); `passive` reads no gains."""
from __future__ import annotations

import hashlib

import numpy as np
import pytest

from bench.offline import make_control
from sim_plant.offline import TRACE_KEYS, run_drop
from sim_plant.rig import load_rig

# (name, actuator, config, substeps, ideal_state) -> sha256, first peak of mq. Recorded anew when
# the metrics gained peak_damper_force_N: each old digest came out again without that key
CASES = [
    (("pid-mq", "semi-active", {"pid-mq": {"kp": 0.5}}, 2, False),
     "33e1abdfc84cc884e5631422ce6bbe9bd6d9a9ff63cb0b6c6ddef353f545fc28", 65.42442928167576),
    (("pid-mq", "semi-active", None, 2, False),
     "fbd4c713a502a2937dcdcebe8b60e3dd353c6bb65e8f39d47204c15dc798be68", 50.80252612540168),
    (("pid-mq", "semi-active", {"pid-mq": {"kp": 2.0}}, 10, False),
     "b754ab307179fa7d353b6b27b9e17ecdc8c1c3d498acb780fb80e54d23a1a41b", 64.6044623052988),
    (("pid-ms", "semi-active", None, 2, False),
     "b7b9a0224746a454e5f2aa9d30a6b9ff5bde8636f040c18f498ed408cd927191", 57.54692027768128),
    # the smc's recorded anew for its contact anchor and gains (2026-12-24); bench-tune check's
    # 0.4 m seed-0 rows: 45.97519 (semi-active), 51.40167 (active)
    (("smc", "semi-active", None, 2, False),
     "9ac06f16ae1903781a9d91b58b16566bd4ab80b515bc6bfc9472a1f734c26a23", 45.974994245004126),
    (("smc", "active", None, 2, False),
     "abefc96a5201da448d12f091c457da7445fe9d98cd3511baaed1c57e742e0aaa", 51.396793240132325),
    (("pid-mq", "active", None, 2, True),
     "06536e1a2080cd14a2d6654469480876416151801cb83977bc1213a53c0574bf", 40.442245767568),
    (("passive", "semi-active", None, 2, False),
     "8f235da8fb334129a40f2a2c6f847031bfbe0d1251c5959f6545e658fe0828ea", 65.67527039950524),
    # the table valve's squares are products since the tick is compiled (pow differed from a
    # product in the last bit now and then): a new hash, the same first peak to the last digit
    (("pid-mq", "semi-active", {"semi_active": {"valve_model": "table"}}, 2, False),
     "e0cd734aa5c98f52ae5ab8818303cb13a99a8dbcd47e44bed719c1bb97ec0b1f", 50.80305035279729),
]

# bench-perf offline batch: gain index of the 1,000-point sweep -> (kp, first peak), 2 substeps
SWEEP = {0: (12.545975, 59.198870434833594), 1: (12.633884734734734, 59.16277032489107),
         137: (24.58960865865866, 55.357668734190426), 333: (41.81991666666667, 51.93655990080969),
         500: (56.500842367367376, 50.08950934955368), 666: (71.09385833333334, 48.886211989319804),
         871: (89.11535395395396, 47.90926666044299), 999: (100.3678, 47.53733530954588)}


def _fingerprint(name, act, cfg, sub, ideal):
    rig = load_rig()
    log, cmds = [], []
    ctl = make_control(name, act, rig, config=cfg, drop_height=0.4, ideal_state=ideal, log=log)

    def wrapped(t, rd, tr):
        c = ctl(t, rd, tr)
        cmds.append((c.current_mA, c.force_N, c.enable))
        return c

    res = run_drop(rig, 0.4, control=wrapped, actuator=act, duration=1.5, substeps=sub)
    h = hashlib.sha256()
    for k in TRACE_KEYS:
        h.update(np.ascontiguousarray(res.traces[k], dtype=float).tobytes())
    h.update(np.array(cmds, dtype=float).tobytes())
    keys = sorted(log[0])
    h.update(np.array([[float(d[k]) for k in keys] for d in log]).tobytes())
    h.update(repr(sorted((k, repr(v)) for k, v in res.metrics.items())).encode())
    return h.hexdigest(), res.metrics["first_peak_mq_mps2"]


@pytest.mark.parametrize("case,digest,peak", CASES, ids=[
    f"{c[0]}-{c[1]}-{c[3]}{'-ideal' if c[4] else ''}-{i}" for i, (c, _, _) in enumerate(CASES)])
def test_drop_fingerprint(case, digest, peak):
    got, pk = _fingerprint(*case)
    assert pk == peak
    assert got == digest


def test_sweep_first_peaks():
    from bench.perf.offline import sweep_drop
    from controller.registry import default_config
    kp0 = float(default_config()["pid-mq"]["kp"])
    gains = np.linspace(0.25, 2.0, 1000) * kp0
    for i, (kp, peak) in SWEEP.items():
        assert float(gains[i]) == kp
        assert sweep_drop(gains[i], 2) == peak
