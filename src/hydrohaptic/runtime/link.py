"""UDP link between the stations, loopback by default, with an optional impairment layer.

:class:`UdpLink` is a non-blocking UDP socket: :meth:`UdpLink.send` never blocks and
:meth:`UdpLink.receive` returns what has arrived. An :class:`Impairment` delays, jitters,
drops, duplicates or black-outs outgoing datagrams (seeded, for tests and fault
studies); delayed datagrams leave on a later :meth:`UdpLink.poll` (called by
``receive`` and ``send``).

Example
-------
>>> a = UdpLink(("127.0.0.1", 0)); b = UdpLink(("127.0.0.1", 0))
>>> a.send(b"hi", b.address)
>>> import time; time.sleep(0.01)
>>> [d for d, _ in b.receive()]
[b'hi']
>>> a.close(); b.close()
"""

from __future__ import annotations

import heapq
import random
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass

Address = tuple[str, int]
LOOPBACK = "127.0.0.1"


def parse_address(text: str, default_host: str = LOOPBACK) -> Address:
    """``"HOST:PORT"`` or ``":PORT"`` or ``"PORT"`` -> (host, port).

    Raises
    ------
    ValueError
        If the port is not an integer in 0..65535 or the host is empty after a colon.
    """
    host, sep, port_s = text.rpartition(":")
    if not sep:
        host, port_s = default_host, text
    host = host or default_host
    try:
        port = int(port_s)
    except ValueError:
        raise ValueError(f"bad address {text!r}: port {port_s!r} is not an integer") from None
    if not 0 <= port <= 65535:
        raise ValueError(f"bad address {text!r}: port {port} outside 0..65535")
    return host, port


@dataclass
class Impairment:
    """Outgoing-datagram impairments.

    Attributes
    ----------
    delay : float
        Constant one-way delay, s.
    jitter : float
        Extra uniform delay in [0, jitter], s (datagrams may be reordered).
    loss : float
        Probability of dropping a datagram, 0..1.
    duplicate : float
        Probability of sending a datagram twice, 0..1.
    seed : int
        Seeds the draws.
    """

    delay: float = 0.0
    jitter: float = 0.0
    loss: float = 0.0
    duplicate: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("delay", "jitter"):
            if not (getattr(self, name) >= 0.0):
                raise ValueError(f"Impairment.{name} must be >= 0")
        for name in ("loss", "duplicate"):
            if not (0.0 <= getattr(self, name) <= 1.0):
                raise ValueError(f"Impairment.{name} must be in [0, 1]")
        self.rng = random.Random(self.seed)
        self.blackout_until = -1.0
        self.dropped = 0


class UdpLink:
    """Non-blocking UDP endpoint.

    Parameters
    ----------
    local : (str, int)
        Address to bind; port 0 picks a free one. Default loopback.
    impairment : Impairment, optional
        Applied to outgoing datagrams.
    clock : callable
        Time source for the impairment queue, s.
    """

    def __init__(self, local: Address = (LOOPBACK, 0), impairment: Impairment | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        self.sock.bind(local)
        self.impairment = impairment
        self.clock = clock
        self._queue: list[tuple[float, int, bytes, Address]] = []
        self._n = 0
        self.sent = 0
        self.received = 0
        self.send_errors = 0

    @property
    def address(self) -> Address:
        """Bound (host, port)."""
        host, port = self.sock.getsockname()[:2]
        return str(host), int(port)

    def blackout(self, duration: float) -> None:
        """Drop every outgoing datagram for ``duration`` s from now (needs an impairment)."""
        if self.impairment is None:
            self.impairment = Impairment()
        self.impairment.blackout_until = self.clock() + duration

    def _raw_send(self, data: bytes, addr: Address) -> None:
        try:
            self.sock.sendto(data, addr)
            self.sent += 1
        except OSError:  # full buffer, unreachable port: a lost datagram, not a crash
            self.send_errors += 1

    def send(self, data: bytes, addr: Address) -> None:
        """Send (or queue, under impairment) one datagram; never blocks or raises OSError."""
        imp = self.impairment
        if imp is None:
            self._raw_send(data, addr)
            return
        now = self.clock()
        if now < imp.blackout_until or imp.rng.random() < imp.loss:
            imp.dropped += 1
            return
        copies = 2 if imp.rng.random() < imp.duplicate else 1
        for _ in range(copies):
            due = now + imp.delay + imp.rng.uniform(0.0, imp.jitter)
            self._n += 1
            heapq.heappush(self._queue, (due, self._n, data, addr))
        self.poll()

    def poll(self) -> None:
        """Send the delayed datagrams that are due."""
        if not self._queue:
            return
        now = self.clock()
        while self._queue and self._queue[0][0] <= now:
            _, _, data, addr = heapq.heappop(self._queue)
            self._raw_send(data, addr)

    def receive(self, max_count: int = 256) -> list[tuple[bytes, Address]]:
        """Datagrams that have arrived (at most ``max_count``), oldest first."""
        self.poll()
        out: list[tuple[bytes, Address]] = []
        for _ in range(max_count):
            try:
                data, addr = self.sock.recvfrom(2048)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # ICMP port unreachable surfaces here on Linux
                continue
            out.append((data, (str(addr[0]), int(addr[1]))))
        self.received += len(out)
        return out

    def close(self) -> None:
        """Close the socket."""
        self.sock.close()
