"""Offline closed-loop drops are bit for bit what they were: fingerprints (sha256 of every trace,
every command, every internals value and the metrics) recorded from real runs of the code before
the offline speed work (commit a23d682), and the first peaks of the bench-perf gain sweep.

Any change to the plant, the sensor model, the control stack or run_drop that alters a single bit
of a result fails here (the loop and bench-replay rely on ControlStack.step being deterministic
and identical)."""
from __future__ import annotations

import hashlib

import numpy as np
import pytest

from bench.offline import make_control
from sim_plant.offline import TRACE_KEYS, run_drop
from sim_plant.rig import load_rig

# (name, actuator, config, substeps, ideal_state) -> sha256, first peak of mq
CASES = [
    (("pid-mq", "semi-active", {"pid-mq": {"kp": 0.5}}, 2, False),
     "efe489c7ced5d07dd2c0c520c0a8a16a701971eb2554c54a91f42a494ea8123c", 65.31469808352368),
    (("pid-mq", "semi-active", None, 2, False),
     "4b235be837b19909b0bb7a8bb7f9305eb878a4cdee5f5605d05c3079b238b96d", 45.9759445097028),
    (("pid-mq", "semi-active", {"pid-mq": {"kp": 2.0}}, 10, False),
     "6a0b7f33ae43e19dc0f95e507dfa25f42d2dfe92145e7b6aeee2dac93de4c2ad", 64.14128424078311),
    (("pid-ms", "semi-active", None, 2, False),
     "fc59729d258567851486bbe8ae03c49a5179385ebc59ce44ba599d17554ed412", 46.17827520606848),
    (("smc", "semi-active", None, 2, False),
     "785350bef544aaf0f3b1de3bb4e4581b0f0b6382036663e95b28670dd637c88d", 46.02489571219668),
    (("smc", "active", None, 2, False),
     "fa1420264595c4c5bd7e958d50738f8e6f4f813a3b53d29794e89748fd52f449", 31.311949243276878),
    (("pid-mq", "active", None, 2, True),
     "43d51d22b7e7302bcf99d0af03be2159ed775c0dd6abbb7676ca76c6fb82091e", 32.63587511555528),
    (("passive", "semi-active", None, 2, False),
     "71ec002d34cc7fe7c4eb81e05df4c4ddfab7680610c5d67df6ae68f6ce1d83ac", 65.67527039950524),
    (("pid-mq", "semi-active", {"semi_active": {"valve_model": "table"}}, 2, False),
     "f0a5fa7cf351232ac888d78cff6606a34764c4612ca7e950f763920671370f41", 45.975963700551816),
]

# bench-perf offline batch: gain index of the 1,000-point sweep -> (kp, first peak), 2 substeps
SWEEP = {0: (60.0, 48.180885196328575), 1: (60.42042042042042, 48.15617401495046),
         137: (117.5975975975976, 46.51485501277335), 333: (200.0, 46.02049482618119),
         500: (270.2102102102102, 45.97511613603049), 666: (340.0, 45.98308739677223),
         871: (426.18618618618615, 45.99373787962419), 999: (480.0, 45.99373787962419)}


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
