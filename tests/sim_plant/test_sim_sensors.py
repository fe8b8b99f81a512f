"""Sensor models: specific force, noise level, quantisation, range, bias, seeding, perfect switch."""
import dataclasses
import math

import numpy as np
import pytest

from sim_plant.models import rest_state
from sim_plant.rig import load_rig
from sim_plant.sensors import SensorSuite
from sim_plant.stepper import Plant

RIG = load_rig()


def _truth(acc=(0.0, 0.0, 0.0), force=100.0, stroke=0.05):
    p = Plant(RIG, 0.4)
    return dataclasses.replace(p.truth, acc=acc, damper_force=force, stroke=stroke)


def test_perfect_sensors_read_specific_force():
    s = SensorSuite(RIG, perfect=True)
    free = s.sample(_truth(acc=(-RIG.g,) * 3))
    assert (free.acc_mq, free.acc_ms, free.acc_mns) == (0.0, 0.0, 0.0)
    p = Plant(RIG, 0.4)
    p.set_state(rest_state(RIG))
    rest = s.sample(p.truth)
    assert rest.acc_mq == pytest.approx(RIG.g) and rest.acc_mns == pytest.approx(RIG.g)
    assert rest.stroke == pytest.approx(RIG.static_deflections()["suspension"])


def test_noise_bias_and_quantisation():
    s = SensorSuite(RIG, seed=1)
    tr = _truth(acc=(1.0 - RIG.g, 0.0, 0.0), force=1234.5, stroke=0.1)
    r = [s.sample(tr) for _ in range(4000)]
    acc = np.array([x.acc_mq for x in r])
    spec = RIG.sensors.accelerometer
    sigma = spec.noise_density * math.sqrt(RIG.sensors.sample_rate_hz / 2)
    assert acc.mean() == pytest.approx(1.0 + spec.bias, abs=5 * sigma / math.sqrt(len(acc)) + 1e-3)
    assert acc.std() == pytest.approx(math.hypot(sigma, spec.resolution / math.sqrt(12)), rel=0.1)
    # Quantised: every reading is a multiple of the resolution.
    q = spec.resolution
    assert np.allclose(np.round(acc / q) * q, acc, atol=1e-9)
    f = np.array([x.force for x in r])
    assert f.mean() == pytest.approx(1234.5 + RIG.sensors.force.bias, abs=0.5)


def test_range_clips():
    s = SensorSuite(RIG, seed=0)
    big = s.sample(_truth(acc=(1e4, -1e4, 0.0), force=1e6, stroke=1.0))
    a = RIG.sensors.accelerometer.range
    assert big.acc_mq == pytest.approx(a, abs=RIG.sensors.accelerometer.resolution)
    assert big.acc_ms == pytest.approx(-a, abs=RIG.sensors.accelerometer.resolution)
    assert big.force == pytest.approx(RIG.sensors.force.range, abs=RIG.sensors.force.resolution)
    assert big.stroke == pytest.approx(RIG.sensors.stroke.range, abs=1e-4)


def test_seeded():
    tr = _truth()
    a = [SensorSuite(RIG, seed=7).sample(tr) for _ in range(1)] + \
        [SensorSuite(RIG, seed=7).sample(tr)]
    assert a[0] == a[1]
    b = SensorSuite(RIG, seed=8).sample(tr)
    assert b != a[0]


def _unquantised(rig):
    sp = rig.sensors
    return dataclasses.replace(rig, sensors=dataclasses.replace(
        sp, accelerometer=dataclasses.replace(sp.accelerometer, resolution=0.0),
        stroke=dataclasses.replace(sp.stroke, resolution=0.0)))


@pytest.mark.parametrize("rig", [RIG, _unquantised(RIG)], ids=["default", "no-quantisation"])
def test_block_noise_is_the_per_sample_sequence(rig):
    """Noise drawn a block at a time gives, sample for sample, the readings of one draw of 5 per
    sample from the same seed (the sequence seeded results and replays were recorded with), across
    block boundaries, with the truth changing every sample (clipped at the end); the inlined
    arithmetic of `sample` is each channel's `read`."""
    from sim_plant import sensors
    s = SensorSuite(rig, seed=42)
    rng = np.random.default_rng(42)
    g = RIG.g
    for k in range(2 * sensors.NOISE_BLOCK + 7):
        tr = _truth(acc=(0.01 * k - g, 0.5, -3.0), force=30.0 * k, stroke=8e-4 * k)
        n = rng.standard_normal(5).tolist()
        want = (tr.t, s.acc.read(tr.acc[0] + g, n[0]), s.acc.read(tr.acc[1] + g, n[1]),
                s.acc.read(tr.acc[2] + g, n[2]), s.force.read(tr.damper_force, n[3]),
                s.stroke.read(tr.stroke, n[4]))
        got = s.sample(tr)
        assert dataclasses.astuple(got) == want, k
        assert type(got) is sensors.SensorReading and got == sensors.SensorReading(*want)
    assert got.stroke == s.stroke.read(1.0, 0.0)  # the last samples are clipped
    with pytest.raises(dataclasses.FrozenInstanceError):
        got.force = 0.0


def test_noise_is_what_the_samples_would_consume():
    """`noise(n)` hands out the next n samples' noise and leaves the suite where n samples would."""
    a, b = SensorSuite(RIG, seed=7), SensorSuite(RIG, seed=7)
    tr = _truth(acc=(0.0, 0.0, 0.0), force=0.0, stroke=0.0)
    for n in (3, 250, 1, 0, 600):
        got = b.noise(n)
        want = []
        for _ in range(n):
            want += a._noise[a._next:a._next + 5] if a._next < len(a._noise) else []
            a.sample(tr)
            if len(want) < 5 * (_ + 1):  # the block was refilled by this sample
                want += a._noise[a._next - 5:a._next]
        assert got == want and len(got) == 5 * n
        assert (a._next, a._noise) == (b._next, b._noise)
    assert a.sample(tr) == b.sample(tr)
