"""Datagram links between the stations: UDP (loopback by default) or in memory, with one
impairment layer for both.

:class:`UdpLink` is a non-blocking UDP socket and :class:`MemoryLink` an endpoint on an
in-process :class:`MemoryNetwork` (a simulated session); both are a
:class:`DatagramLink`: :meth:`UdpLink.send` never blocks and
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
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

Address = tuple[str, int]
LOOPBACK = "127.0.0.1"
#: Datagrams a station takes from its link in one base tick (1 ms). The genuine peer
#: sends about 0.11 a tick (100 Hz frames, 10 Hz heartbeats); a flood costs a tick at
#: most this many checks (about 10 us each with an AEAD: 0.3 ms), so the loop keeps
#: its period; the rest wait in the socket, which drops what does not fit.
TICK_DATAGRAMS = 32


def is_loopback(host: str) -> bool:
    """Whether ``host`` names this machine only (127.0.0.0/8, ::1, localhost) or the
    in-process memory network; ``0.0.0.0`` and every other address are not."""
    import ipaddress

    if host in ("localhost", MEMORY_HOST):
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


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


class DatagramLink:
    """One endpoint of a datagram link, with the impairment layer common to every transport.

    :meth:`send` never blocks or raises: an :class:`Impairment` drops, delays, jitters,
    duplicates or black-outs outgoing datagrams by :attr:`clock` (wall time live, the
    simulated clock in a dry run), and the delayed ones leave on a later :meth:`poll`
    (called by :meth:`send` and :meth:`receive`). Transports implement
    :meth:`_raw_send`, :meth:`_raw_receive`, :attr:`address` and :meth:`close`.

    Parameters
    ----------
    impairment : Impairment, optional
        Applied to outgoing datagrams.
    clock : callable
        Time source of the impairment queue, s.
    """

    def __init__(self, impairment: Impairment | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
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
        raise NotImplementedError

    def _raw_send(self, data: bytes, addr: Address) -> None:
        raise NotImplementedError

    def _raw_receive(self, max_count: int) -> list[tuple[bytes, Address]]:
        raise NotImplementedError

    def close(self) -> None:
        """Release the endpoint (idempotent)."""

    def maybe_pending(self) -> bool:
        """False only when :meth:`receive` would certainly return nothing (a cheap test
        for the 1 kHz path; a socket cannot tell without a system call: True)."""
        return True

    def blackout(self, duration: float) -> None:
        """Drop every outgoing datagram for ``duration`` s from now (needs an impairment)."""
        if self.impairment is None:
            self.impairment = Impairment()
        self.impairment.blackout_until = self.clock() + duration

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
        now = self.clock() + 1e-9  # a datagram due at this tick is not a float ulp late
        while self._queue and self._queue[0][0] <= now:
            _, _, data, addr = heapq.heappop(self._queue)
            self._raw_send(data, addr)

    def receive(self, max_count: int = 256) -> list[tuple[bytes, Address]]:
        """Datagrams that have arrived (at most ``max_count``), oldest first."""
        self.poll()
        out = self._raw_receive(max_count)
        self.received += len(out)
        return out


class UdpLink(DatagramLink):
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
        super().__init__(impairment, clock)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        self.sock.bind(local)

    @property
    def address(self) -> Address:
        """Bound (host, port)."""
        host, port = self.sock.getsockname()[:2]
        return str(host), int(port)

    def _raw_send(self, data: bytes, addr: Address) -> None:
        try:
            self.sock.sendto(data, addr)
            self.sent += 1
        except OSError:  # full buffer, unreachable port: a lost datagram, not a crash
            self.send_errors += 1

    def _raw_receive(self, max_count: int) -> list[tuple[bytes, Address]]:
        out: list[tuple[bytes, Address]] = []
        for _ in range(max_count):
            try:
                data, addr = self.sock.recvfrom(2048)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # ICMP port unreachable surfaces here on Linux
                continue
            out.append((data, (str(addr[0]), int(addr[1]))))
        return out

    def close(self) -> None:
        """Close the socket."""
        self.sock.close()


#: Host part of :class:`MemoryLink` addresses.
MEMORY_HOST = "memory"


class MemoryNetwork:
    """Datagrams between endpoints of one process, delivered at once (no sockets).

    What :class:`UdpLink` does on loopback, without the kernel: a datagram sent to a
    bound address is queued for its endpoint, one sent to an unbound address is lost.
    Impairments (delay, jitter, loss, duplication, blackouts) are those of the sending
    :class:`DatagramLink`, on its clock: a simulated session gets the same seeded
    impairments on either transport.

    Example
    -------
    >>> net = MemoryNetwork()
    >>> a, b = MemoryLink(net), MemoryLink(net)
    >>> a.send(b"hi", b.address)
    >>> [d for d, _ in b.receive()]
    [b'hi']
    """

    def __init__(self) -> None:
        self._inbox: dict[Address, deque[tuple[bytes, Address]]] = {}
        self._next_port = 1

    def bind(self, port: int = 0) -> Address:
        """Reserve ``(MEMORY_HOST, port)`` (port 0: the next free one)."""
        if port == 0:
            while (MEMORY_HOST, self._next_port) in self._inbox:
                self._next_port += 1
            port = self._next_port
        addr = (MEMORY_HOST, int(port))
        if addr in self._inbox:
            raise OSError(f"address {addr} already bound on this memory network")
        self._inbox[addr] = deque()
        return addr

    def unbind(self, addr: Address) -> None:
        """Release an address (queued datagrams are dropped)."""
        self._inbox.pop(addr, None)

    def deliver(self, data: bytes, src: Address, dst: Address) -> bool:
        """Queue ``data`` for ``dst``; False when nothing is bound there (lost)."""
        box = self._inbox.get(dst)
        if box is None:
            return False
        box.append((data, src))
        return True

    def take(self, addr: Address, max_count: int) -> list[tuple[bytes, Address]]:
        """Up to ``max_count`` datagrams queued for ``addr``, oldest first."""
        box = self._inbox.get(addr)
        if not box:
            return []
        n = min(max_count, len(box))
        return [box.popleft() for _ in range(n)]


class MemoryLink(DatagramLink):
    """An endpoint on a :class:`MemoryNetwork` (the in-memory link of a simulated session).

    Parameters
    ----------
    network : MemoryNetwork
    port : int
        0 picks a free one.
    impairment : Impairment, optional
    clock : callable
    """

    def __init__(self, network: MemoryNetwork, port: int = 0,
                 impairment: Impairment | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        super().__init__(impairment, clock)
        self.network = network
        self._address: Address | None = network.bind(port)
        self._box = network._inbox[self._address]

    @property
    def address(self) -> Address:
        """Bound (host, port)."""
        if self._address is None:
            raise OSError("memory link is closed")
        return self._address

    def _raw_send(self, data: bytes, addr: Address) -> None:
        if self._address is None or not self.network.deliver(data, self._address, addr):
            self.send_errors += 1
            return
        self.sent += 1

    def _raw_receive(self, max_count: int) -> list[tuple[bytes, Address]]:
        if self._address is None:
            return []
        return self.network.take(self._address, max_count)

    def maybe_pending(self) -> bool:
        """Whether datagrams have arrived or delayed ones wait to leave."""
        return bool(self._box) or bool(self._queue)

    def receive(self, max_count: int = 256) -> list[tuple[bytes, Address]]:
        """Datagrams that have arrived (at most ``max_count``), oldest first."""
        if self._queue:
            self.poll()
        if not self._box:  # the 1 kHz path: nothing arrived
            return []
        out = self._raw_receive(max_count)
        self.received += len(out)
        return out

    def close(self) -> None:
        """Release the address."""
        if self._address is not None:
            self.network.unbind(self._address)
            self._address = None
