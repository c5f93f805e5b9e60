"""The simulated autopilot's link plumbing: its UDP writer and receive-side statistics."""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

__all__ = ["LinkGate", "rate_summary"]


class LinkGate:
    """The connection's writer: every client heard from in the last 5 s gets each packet
    (one that went away must not cost the others theirs, as pymavlink's udpin server's
    single try around its send loop would), and nothing while a link-loss fault is on."""

    def __init__(self, conn: Any, sim: Any) -> None:
        self.conn, self.sim = conn, sim

    def write(self, buf: bytes) -> None:
        if self.sim.link_down():
            return
        clients = getattr(self.conn, "clients", None)
        if clients is None:
            self.conn.write(buf)  # TCP
            return
        now = time.time()
        alive = self.conn.clients_last_alive
        for address in list(clients):
            if now - alive.get(address, 0.0) > 5.0:
                clients.discard(address)
                continue
            try:
                self.conn.port.sendto(buf, address)
            except OSError:
                continue  # ECONNREFUSED from an earlier send to a client that left


def rate_summary(arrivals_s: list[float], stamps_us: list[int] | None = None
                  ) -> dict[str, float]:
    """Return the rate and gaps of a received stream (and how often its stamps went back)."""
    out: dict[str, float] = {"n": len(arrivals_s), "hz": math.nan, "gap_median_ms": math.nan,
                             "gap_p99_ms": math.nan, "gap_max_ms": math.nan}
    if len(arrivals_s) >= 2:
        gaps_ms = np.diff(np.asarray(arrivals_s)) * 1e3
        out.update(hz=(len(arrivals_s) - 1) / (arrivals_s[-1] - arrivals_s[0]),
                   gap_median_ms=float(np.median(gaps_ms)),
                   gap_p99_ms=float(np.percentile(gaps_ms, 99)),
                   gap_max_ms=float(np.max(gaps_ms)))
    if stamps_us is not None:
        out["stamps_backwards"] = int(np.sum(np.diff(np.asarray(stamps_us)) <= 0)) \
            if len(stamps_us) >= 2 else 0
    return out
