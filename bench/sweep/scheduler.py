"""An existing Dask scheduler's address, checked in seconds before an engine uses it: Dask's
Client waits 30 s for an address that does not answer, and raises twice for one without a port."""
from __future__ import annotations

import socket

CONNECT_S = 5.0  # an address that does not answer within this is refused


class SchedulerError(ValueError):
    """A --scheduler address that cannot be used: one line, naming it."""


def check_scheduler(address: str, timeout_s: float = CONNECT_S) -> None:
    """ADDRESS parsed ("tcp://HOST:PORT") and answering within `timeout_s`, else SchedulerError."""
    try:
        from distributed.comm import get_address_host_port
    except ImportError:
        raise SchedulerError(f"--scheduler {address}: needs dask.distributed, which is not "
                             "installed") from None
    try:
        host, port = get_address_host_port(address)
        if not host:
            raise ValueError("no host")
        if not 0 < port < 65536:  # (else the connect says "Connection refused")
            raise ValueError(f"port {port} is not 1-65535")
    except ValueError as e:
        raise SchedulerError(f"--scheduler {address}: not a scheduler address ({e}; e.g. "
                             "tcp://10.0.0.5:8786)") from None
    try:
        socket.create_connection((host, port), timeout=timeout_s).close()
    except OSError as e:
        why = e.strerror or str(e) or type(e).__name__
        raise SchedulerError(f"--scheduler {address}: no scheduler answers there within "
                             f"{timeout_s:g} s ({why})") from None
