"""The rig's release status arriving after the last sample of a poll, or in a poll without any
sample (real time: frames come in bursts): the law must still start on the next samples, with the
run time counted from release (found on a real-time bench-run: CONTROLLER_ERROR at release)."""
import can
import pytest

from bench.offline import plant_model_from_rig, valve_params_from_rig
from bench.pipeline import Pipeline
from controller.registry import make_stack
from drivers import codec
from drivers.rig_io import RigIO
from sim_plant.rig import load_rig

RIG = load_rig()
G = RIG.g


class _Bus:
    def __init__(self):
        self.q = []

    def recv(self, timeout=None):
        return self.q.pop(0) if self.q else None

    def send(self, msg, timeout=None):
        pass


def _msg(fid, data):
    return can.Message(arbitration_id=fid, data=data, is_extended_id=False)


def _sample_frames(enc, k, acc=G):
    return [_msg(f, d) for f, d in enc.sensor(codec.SensorSample(k, acc, acc, acc, 0.0, 0.0))]


def _released(enc):
    st = codec.RigStatus(codec.RIG_RELEASED, True, False, False, True, 0.4, 0.0, 0)
    return [_msg(*enc.encode(st))]


@pytest.mark.parametrize("layout", ["status after the sample", "status alone"])
def test_release_status_late_in_a_poll_still_starts_the_law(layout):
    stack = make_stack("pid-mq", "semi-active", {}, plant_model_from_rig(RIG),
                       valve_params_from_rig(RIG))
    bus, enc = _Bus(), codec.Encoder()
    io = RigIO(bus)
    pipe = Pipeline(stack, 1000.0, (0.4,) * 3, tare_n=10)
    polls = [_sample_frames(enc, 0)]
    if layout == "status after the sample":
        polls.append(_sample_frames(enc, 1) + _released(enc))
    else:
        polls += [_sample_frames(enc, 1), _released(enc)]
    polls += [_sample_frames(enc, k, acc=0.0) for k in (2, 3, 4)]
    steps = []
    for i, frames in enumerate(polls):
        bus.q.extend(frames)
        res = io.poll()
        if i == 1:
            pipe.release()  # the loop's release cycle: the rig confirms it in what follows
        steps += pipe.observe(res.samples, frames)
    # the three free-fall samples are the first three steps of the released rig
    assert [round(s.m.t * 1000) for s in steps] == [1, 2, 3]
    assert [s.index for s in steps] == [2, 3, 4]
