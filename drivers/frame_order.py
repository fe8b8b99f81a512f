"""Frame order on the sensor channels: duplicated, replayed and out-of-order frames.

The E2E counter (4 bits) and the CRC say a frame is intact and which one follows which; they do
not say it is new. Three faults pass both checks and each looks like something else to the
decoder alone:

- **duplicate**: the frame just received, again (same bytes) while the stream goes on (a
  repeat alone in its poll is a frozen sender: the decoder's stale path, `SENSOR_STALE`);
- **replay**: an older frame, intact, sent again (a counter rewind): its bytes match one of the
  last `history` frames of its ID; one older than that, or rebuilt, shows by its sample counter
  falling behind (RigIO checks it once decoded);
- **out of order**: frame n after n+1: the decoder saw n+1 as a jump (frames lost); n then
  fills that gap. In one poll the jump's error is replaced by this one, so the fault is named
  for what happened.

None of these frames is used (a sample never goes backwards) and none reaches the decoder, so
its counter state stays on the genuine stream (the next frame is in sequence, no second fault).
`RigIO` calls `check` before decoding a sensor frame and `accepted` after; `FrameError` kinds
`duplicate`, `replay`, `order`.
"""
from __future__ import annotations

from collections import deque

from . import codec
from .codec import FrameError

_SENSOR_NAMES = {codec.ID_SENSOR_ACC: "SENSOR_ACC", codec.ID_SENSOR_FS: "SENSOR_FS"}
ORDER_KINDS = ("duplicate", "replay", "order")


class _Stream:
    __slots__ = ("last", "last_poll", "last_c", "recent", "gaps", "seq")

    def __init__(self, history: int):
        self.last: bytes | None = None
        self.last_poll = -1
        self.last_c = -1
        self.recent: deque = deque(maxlen=history)  # bytes of the frames accepted before `last`
        # counter skipped -> (poll, error index, seq): a late frame may still fill it
        self.gaps: dict[int, tuple[int, int, int]] = {}
        self.seq = 0  # frames accepted


class FrameOrder:
    def __init__(self, ids=tuple(_SENSOR_NAMES), history: int = 16, gap_polls: int = 2):
        self.streams = {fid: _Stream(history) for fid in ids}
        self.gap_polls = gap_polls
        self.poll = 0

    def new_poll(self) -> None:
        self.poll += 1

    def check(self, fid: int, data: bytes, errors: list) -> FrameError | None:
        """A FrameError for a duplicate / replayed / late frame (not to be decoded, not used),
        or None. An out-of-order frame whose jump error is in `errors` (this poll) replaces it
        there and returns the error too (the caller then does not append it)."""
        st = self.streams[fid]
        if st.last is None or len(data) < 2:
            return None
        c = data[1] & 15
        if c == (st.last_c + 1) & 15:
            return None  # in sequence: the usual case, nothing more to look at
        name = _SENSOR_NAMES.get(fid, f"0x{fid:03X}")
        if data == st.last:
            if st.last_poll == self.poll:
                return FrameError("duplicate", fid, f"{name}: frame with counter {c} received "
                                                    "twice")
            return None  # alone in its poll: the decoder's repeated counter (stale)
        if data in st.recent:
            return FrameError("replay", fid, f"{name}: an earlier frame (counter {c}) received "
                                             f"again after counter {st.last_c}")
        gap = st.gaps.pop(c, None)
        if gap is not None and self.poll - gap[0] <= self.gap_polls and st.seq - gap[2] < 8:
            e = FrameError("order", fid, f"{name}: counter {c} received after {st.last_c}")
            poll, idx, _ = gap
            if poll == self.poll and idx < len(errors) and errors[idx].frame_id == fid \
                    and errors[idx].kind == "counter":
                errors[idx] = e   # the jump was this frame's successor: not frames lost
            return e
        return None

    def accepted(self, fid: int, data: bytes, jump_error_index: int | None = None) -> None:
        """`data` was decoded and used; `jump_error_index`: the decoder reported frames lost
        before it (the counters skipped may still come, late)."""
        st = self.streams[fid]
        c = data[1] & 15
        if jump_error_index is not None and st.last is not None:
            d = (c - st.last_c) & 15
            if 2 <= d <= 8:
                for j in range(1, d):
                    st.gaps[(st.last_c + j) & 15] = (self.poll, jump_error_index, st.seq)
        if st.last is not None:
            st.recent.append(st.last)
        st.last, st.last_poll, st.last_c = data, self.poll, c
        st.seq += 1
        if st.gaps:  # a gap the counter (mod 16) could alias, or too old: forgotten
            for k in [k for k, (p, _, q) in st.gaps.items()
                      if self.poll - p > self.gap_polls or st.seq - q >= 8]:
                del st.gaps[k]

    def reset(self) -> None:
        for fid in list(self.streams):
            self.streams[fid] = _Stream(self.streams[fid].recent.maxlen)
