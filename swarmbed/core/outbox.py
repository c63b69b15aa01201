"""Sending wire messages: one declared publisher per key, a sequence number per key.

Every process sends through an `Outbox`, so every message carries the per-publisher
sequence number the recorder uses to count gaps, and no caller repeats publisher
set-up or congestion-control choices.

Not express by default: Zenoh then packs the messages a process sends in a
burst (the world's N sense frames, a robot's packets, command and telemetry) into one
batch and one write, instead of one write and one wake-up of its send task each.
Measured on the 2-core machine: a burst of 20 puts of 300 bytes costs 8 µs of CPU per
put instead of 40, and a 20-robot lockstep run spent 12 % less CPU in all (the router
27 % less) and ran 13 % faster. A lone message waits a little longer (a ping-pong through
the router: 0.44-0.50 ms instead of 0.38-0.40 ms), since Zenoh batches only what is
already queued.
"""

from __future__ import annotations

import logging
import threading
from typing import TYPE_CHECKING

from swarmbed.core import bus, wire

if TYPE_CHECKING:
    import zenoh

log = logging.getLogger(__name__)


class Outbox:
    def __init__(self, session: zenoh.Session, *, block: bool = True, express: bool = False) -> None:
        self._session = session
        self._block = block
        self._express = express
        self._pubs: dict[str, bus.Publisher] = {}
        self._seq: dict[str, int] = {}
        self._lock = threading.Lock()  # senders in zenoh callback threads and the main loop
        self.sent = 0

    def declare(self, key: str) -> None:
        """Declare the publisher of `key` now (saves the first send's set-up on the hot path)."""
        with self._lock:
            if key not in self._pubs:
                self._pubs[key] = bus.publisher(self._session, key, block=self._block, express=self._express)
                self._seq[key] = 0

    def send(self, key: str, msg: wire.Message) -> None:
        with self._lock:
            pub = self._pubs.get(key)
            if pub is None:
                pub = self._pubs[key] = bus.publisher(self._session, key, block=self._block, express=self._express)
                self._seq[key] = 0
            seq = self._seq[key]
            self._seq[key] = seq + 1
            self.sent += 1
        pub.put(wire.encode(msg, seq))

    def encode_for(self, key: str, msg: wire.Message) -> bytes:
        """`msg` encoded with the next sequence number of `key`, not sent: a message that
        travels inside another (a robot's telemetry inside its command) and is logged as
        if it had come on `key`, gaps counted as for any other."""
        with self._lock:
            seq = self._seq.get(key, 0)
            self._seq[key] = seq + 1
        return wire.encode(msg, seq)

    def close(self) -> None:
        with self._lock:
            for pub in self._pubs.values():
                try:
                    pub.undeclare()
                except Exception:  # the session may already be closed at shutdown
                    pass
            self._pubs.clear()
