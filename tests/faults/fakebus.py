"""Just enough of a python-can bus for RigIO and FaultBus in tests: frames queued by the test
(`feed` ends a poll with None), sends recorded, or refused with ENOBUFS while `refuse` > 0."""
import errno

import can


class ListBus:
    def __init__(self, frames=()):
        self.q, self.sent, self.refuse = list(frames), [], 0

    def feed(self, *msgs):
        self.q.extend(msgs)
        self.q.append(None)

    def recv(self, timeout=None):
        return self.q.pop(0) if self.q else None

    def send(self, msg, timeout=None):
        if self.refuse:
            self.refuse -= 1
            raise can.CanOperationError("Failed to transmit: No buffer space", errno.ENOBUFS)
        self.sent.append(msg)

    def shutdown(self):
        pass
