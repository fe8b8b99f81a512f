"""Frame order on the sensor channels: duplicated, replayed and out-of-order frames.

The E2E counter (4 bits) and the CRC say a frame is intact and which one follows which; they do
not say it is new. Three faults pass both checks and each looks like something else to the
decoder alone:

- **duplicate**: the frame just received, again (same bytes) in the same poll (a repeat alone in
  its poll is a frozen sender: the decoder's stale path, `SENSOR_STALE`);
- **replay**: an older frame, intact, sent again (a counter rewind): its sample counter is not
  after its channel's last frame used (RigIO also checks that for frames whose E2E counter happens to
  be in sequence, 16 frames back);
- **out of order**: frame n after n+1: the decoder saw n+1 as a jump (frames lost); n then
  fills that gap. In one poll the jump's error is replaced by this one, so the fault is named
  for what happened.

None of these frames is used (a sample never goes backwards) and none reaches the decoder, so
its counter state stays on the genuine stream (the next frame is in sequence, no second fault).

Cost: a frame whose E2E counter is the expected one (every frame of a healthy stream) is only
compared with `expect`; RigIO keeps `expect`, `last`, `last_poll` up to date inline after using
a frame (`accepted` does the same and records the gaps of a jump), and calls `check` otherwise.
`FrameError` kinds `duplicate`, `replay`, `order`.
"""
from __future__ import annotations

from . import codec
from .codec import SAMPLE_MODULO, FrameError

NAMES = {codec.ID_SENSOR_ACC: "SENSOR_ACC", codec.ID_SENSOR_FS: "SENSOR_FS"}
ORDER_KINDS = ("duplicate", "replay", "order")
_HALF = SAMPLE_MODULO // 2  # a sample counter this far behind or less is old, not new


def behind(k: int, last_k: int | None) -> bool:
    """Sample counter `k` is not after `last_k` (the channel's last frame used)."""
    return last_k is not None and (last_k - k) % SAMPLE_MODULO < _HALF


class FrameOrder:
    def __init__(self, ids=tuple(NAMES), gap_polls: int = 2):
        self.ids = frozenset(ids)
        self.gap_polls = gap_polls
        self.poll = 0
        self.expect: dict[int, int] = {}     # ID -> the next E2E counter
        self.last: dict[int, bytes] = {}     # ID -> the last frame used
        self.last_poll: dict[int, int] = {}  # ID -> the poll it came in
        # (ID, counter skipped) -> (poll, index of the jump's error, its sample counter, samples
        # complete then): a late frame may fill it for `gap_polls` polls and `gap_samples`
        # samples, if it carries that sample (the counters alias every 16 / 128 frames)
        self.gaps: dict[tuple[int, int], tuple[int, int, int, int]] = {}
        self.gap_samples = 8

    def new_poll(self) -> None:
        self.poll += 1

    def check(self, fid: int, data, errors: list, last_k: int | None,
              n_samples: int = 0) -> FrameError | None:
        """For a frame whose E2E counter is not the expected one: a FrameError for a duplicate /
        replayed / late frame (not to be decoded, not used), or None (decode it). An
        out-of-order frame whose jump error is in `errors` (this poll) replaces it there."""
        last = self.last.get(fid)
        if last is None or len(data) < 2:
            return None
        name = NAMES.get(fid, f"0x{fid:03X}")
        c = data[1] & 15
        if data == last:
            if self.last_poll[fid] == self.poll:
                return FrameError("duplicate", fid, f"{name}: frame with counter {c} received "
                                                    "twice")
            return None  # alone in its poll: the decoder's repeated counter (stale)
        r = codec.decode(fid, bytes(data))  # stateless: the decoder's counters stay as they are
        k = getattr(r, "sample", None)
        gap = self.gaps.get((fid, c))
        if gap is not None and self.poll - gap[0] <= self.gap_polls and k == gap[2] \
                and n_samples - gap[3] <= self.gap_samples:
            del self.gaps[(fid, c)]
            e = FrameError("order", fid, f"{name}: counter {c} received after "
                                         f"{(self.expect[fid] - 1) & 15}")
            poll, idx = gap[0], gap[1]
            if poll == self.poll and idx < len(errors) and errors[idx].frame_id == fid \
                    and errors[idx].kind == "counter":
                errors[idx] = e   # the jump was this frame's successor: not frames lost
            return e
        if k is not None and behind(k, last_k):
            return FrameError("replay", fid, f"{name}: an earlier frame (sample {k}, counter "
                                             f"{c}) received again after sample {last_k}")
        return None

    def accepted(self, fid: int, data, k: int, jump_error_index: int | None = None,
                 n_samples: int = 0) -> None:
        """`data` (sample counter `k`) was decoded and used; `jump_error_index`: the decoder
        reported frames lost before it (the counters skipped may still come, late)."""
        c = data[1] & 15
        prev = self.expect.get(fid)
        if jump_error_index is not None and prev is not None:
            d = (c - prev) & 15  # frames skipped
            if 1 <= d <= 7:
                for j in range(d):  # one frame per sample and ID: counter prev+j is k-(d-j)
                    self.gaps[(fid, (prev + j) & 15)] = (self.poll, jump_error_index,
                                                         (k - d + j) % SAMPLE_MODULO, n_samples)
        self.expect[fid] = (c + 1) & 15
        self.last[fid] = data
        self.last_poll[fid] = self.poll
        if self.gaps:
            for key in [key for key, (p, *_) in self.gaps.items()
                        if self.poll - p > self.gap_polls]:
                del self.gaps[key]

    def reset(self) -> None:
        self.expect.clear()
        self.last.clear()
        self.last_poll.clear()
        self.gaps.clear()
