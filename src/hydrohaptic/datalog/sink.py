"""What every message sink (a log file, a live server, a ROS 2 bridge) shares.

A sink takes ``write(topic, t, **fields)`` (one message at station time ``t``, s) and
``write_block(topic, t, **fields)`` (N messages: ``t`` (N,), each field (N, ...)), then
``flush()`` and ``close()``. Sinks that have no faster way to take a block write it as N
single messages through :func:`block_rows`.
"""

from __future__ import annotations

import math
import time
from array import array
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any, Self

import numpy as np
from numpy.typing import NDArray


class LogError(ValueError):
    """A message or a file that a log cannot take or read (the topic and field named)."""


class MessageSink:
    """The sink interface with what every sink shares: a block written as N single
    messages (a sink with a faster way overrides :meth:`write_block`), nothing to flush,
    use as a context manager (closed on exit)."""

    def write(self, topic: str, t: float, **fields: Any) -> None:
        """One message on ``topic`` at station time ``t`` (s)."""
        raise NotImplementedError

    def write_block(self, topic: str, t: NDArray[np.float64], **fields: Any) -> None:
        """N messages: ``t`` (N,) s, each field (N, ...) (as N :meth:`write`)."""
        for t_i, row in block_rows(topic, t, fields):
            self.write(topic, t_i, **row)

    def flush(self) -> None:
        """Nothing buffered."""

    def close(self) -> None:
        """Release what the sink holds (idempotent)."""

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class FileSink(MessageSink):
    """A sink writing an MCAP file: ``_writer`` (an MCAP writer with ``flush`` and
    ``finish``) on the open file ``_fh``, both set by the subclass's constructor, with
    ``flush_interval`` (s; None: only on :meth:`flush` and :meth:`close`)."""

    _writer: Any
    _fh: IO[bytes]
    path: Path
    flush_interval: float | None
    _last_flush: float
    _closed: bool

    def _open_file(self, path: str | Path, chunk_size: int,
                   flush_interval: float | None) -> None:
        """Check the file sink's settings (LogError naming the one that is wrong), then set
        ``path`` and ``flush_interval`` and open ``_fh`` for writing."""
        self.path = Path(path)
        if not self.path.parent.exists():
            raise LogError(f"{self.path}: folder {self.path.parent} does not exist")
        if not chunk_size >= 1024:
            raise LogError(f"chunk_size must be >= 1024 bytes, got {chunk_size!r}")
        if flush_interval is not None and not flush_interval > 0.0:
            raise LogError(f"flush_interval must be > 0 s or None, got {flush_interval!r}")
        self.flush_interval = flush_interval
        self._fh = open(self.path, "wb")  # noqa: SIM115 - closed in close()

    def _started(self) -> None:
        """The header and metadata written: on disk at once, the flush interval counted
        from now."""
        self._fh.flush()
        self._last_flush = time.monotonic()
        self._closed = False

    def _maybe_flush(self) -> None:
        """:meth:`flush` when ``flush_interval`` has passed since the last one."""
        if self.flush_interval is not None:
            now = time.monotonic()
            if now - self._last_flush >= self.flush_interval:
                self.flush()
                self._last_flush = now

    def flush(self) -> None:
        """Finish the chunk in progress and hand all bytes to the operating system.

        Not an fsync: the data survive the death of this process, not of the machine.
        """
        if not self._closed:
            self._writer.flush()

    def close(self) -> None:
        """Finish the file (idempotent)."""
        if not self._closed:
            self._writer.finish()
            self._fh.close()
            self._closed = True


def jsonable(v: Any) -> Any:
    """``v`` in plain Python types for JSON: arrays as (nested) lists, numpy scalars as
    Python numbers, lists, tuples and dicts converted item by item."""
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.floating | np.integer):
        return v.item()
    if isinstance(v, list | tuple):
        return [jsonable(x) for x in v]
    if isinstance(v, dict):
        return {k: jsonable(x) for k, x in v.items()}
    return v


def block_rows(topic: str, t: NDArray[np.float64], fields: dict[str, Any]
               ) -> Iterator[tuple[float, dict[str, Any]]]:
    """The N messages of a block, ``(t_i, fields_i)`` in order.

    Raises
    ------
    LogError
        When ``t`` is not (N,) or a field's first dimension is not N (checked for every
        field before the first message is given, so nothing of a bad block is written).
    """
    t = np.asarray(t, dtype=np.float64)
    n = int(t.shape[0]) if t.ndim == 1 else -1
    if n < 0:
        raise LogError(f"{topic}: times of shape {t.shape}, need (N,)")
    cols = {k: np.asarray(v) for k, v in fields.items()}
    for key, col in cols.items():
        if col.ndim < 1 or col.shape[0] != n:
            raise LogError(f"{topic}.{key}: shape {col.shape} for {n} messages")
    for i in range(n):
        yield float(t[i]), {k: c[i] for k, c in cols.items()}


_SCALARS = (float, int, np.float64, np.float32, np.int64, np.int32)
"""Types of a number field that :class:`BatchingSink` buffers (others go to the writer)."""
_SCALAR_TYPES = frozenset(_SCALARS)


def _numeric_widths(fields: dict[str, Any]) -> dict[str, int] | None:
    """Per field, 0 for a number or the length of a flat sequence of numbers; None when
    some field is neither (a string, a nested list): such a message is not batched."""
    widths: dict[str, int] = {}
    for key, v in fields.items():
        if type(v) in _SCALARS:
            widths[key] = 0
            continue
        if isinstance(v, str | bytes) or not hasattr(v, "__len__"):
            return None
        try:
            a = np.asarray(v)
        except (TypeError, ValueError, OverflowError):  # ragged, nested: the writer's to name
            return None
        if a.ndim != 1 or a.dtype.kind not in "fiu":
            return None
        widths[key] = int(a.shape[0])
    return widths


_NDARRAY = np.ndarray
_F8 = np.dtype(np.float64)
_monotonic = time.monotonic


class _TopicBuffer:
    """The buffered messages of one topic, row after row in one flat ``array('d')``: per
    message its time, then each field's number or numbers (``widths``: 0 for a number,
    else the sequence's length). ``array('d')`` converts and checks each number as it is
    appended (a str, None, a nested list or an int beyond float range raise), so a message
    that does not fit is refused at its call, as a numpy row assignment would; copying a
    message costs about half of that assignment."""

    __slots__ = ("keys", "n", "n_fields", "row_width", "rows", "spec", "widths")

    def __init__(self, widths: dict[str, int]) -> None:
        self.widths = widths
        self.n_fields = len(widths)
        # (field, its length or 0 for a number, its array shape), for the one loop of
        # BatchingSink.write that appends a message
        self.spec = tuple((k, w, (w,)) for k, w in widths.items())
        self.keys = tuple(widths)
        self.row_width = 1 + sum(w or 1 for w in widths.values())
        self.n = 0
        self.rows = array("d")

    def take(self) -> tuple[NDArray[np.float64], dict[str, NDArray[np.float64]]]:
        """The buffered messages as contiguous arrays, ``t`` (n,) and each field (n, k) or
        (n,) (fresh arrays each time: the writer may keep them)."""
        n = self.n
        a = np.frombuffer(self.rows, dtype=np.float64).reshape(n, self.row_width)
        self.rows = array("d")  # the arrays below own their copies
        self.n = 0
        t = a[:, 0].copy()
        cols: dict[str, NDArray[np.float64]] = {}
        c = 1
        for key, w, _ in self.spec:
            if w:
                cols[key] = a[:, c:c + w].copy()
                c += w
            else:
                cols[key] = a[:, c].copy()
                c += 1
        return t, cols


class BatchingSink:
    """A sink that gathers each numeric topic's messages and hands them to ``writer`` as
    blocks (:meth:`write_block`: one numpy encoding for N messages instead of N).

    A message whose fields are all numbers or flat sequences of numbers is copied into
    its topic's buffer (one flat ``array("d")``); the topic's block goes to ``writer.write_block``
    when ``block`` messages are buffered, and every topic's block goes (then
    ``writer.flush()``) when the oldest buffered message was taken more than
    ``max_age_s`` of wall-clock time ago, at the next :meth:`write`; and at
    :meth:`flush` and :meth:`close`. Any other message (events: string fields), the
    first message of a topic and a message whose fields or array lengths differ from
    its topic's buffered ones go straight to ``writer.write`` (after that topic's
    buffered messages), so the writer checks the topic and the fields at once, as
    without batching.

    Each topic's messages reach the writer in the order written, with the same values;
    messages of different topics may be interleaved differently (a file's records are
    then not in log-time order across topics: read by topic, or with a reader that
    orders by log time, e.g. ``mcap``'s ``iter_messages(log_time_order=True)``).

    Parameters
    ----------
    writer : sink
        Any sink (``write``, ``write_block``, ``flush``, ``close``).
    block : int
        Messages per topic per block (>= 1).
    max_age_s : float or None
        Wall-clock seconds a message may wait in the buffer (> 0); default the writer's
        ``flush_interval``, else 0.5 s. A process killed without warning (SIGKILL) loses
        at most the messages of the last ``max_age_s`` plus one gap between writes.
    """

    def __init__(self, writer: Any, block: int = 256, max_age_s: float | None = None
                 ) -> None:
        if not (isinstance(block, int) and block >= 1):
            raise LogError(f"block must be an integer >= 1, got {block!r}")
        if max_age_s is None:
            max_age_s = getattr(writer, "flush_interval", None) or 0.5
        if not max_age_s > 0.0:
            raise LogError(f"max_age_s must be > 0 s, got {max_age_s!r}")
        self.writer = writer
        self.block = block
        self.max_age_s = float(max_age_s)
        self._bufs: dict[str, _TopicBuffer] = {}
        # monotonic time by which the oldest buffered message must go (inf: none buffered)
        self._deadline = math.inf
        self._closed = False

    def write(self, topic: str, t: float, **fields: Any) -> None:
        """Buffer (or pass on) one message on ``topic`` at time ``t`` (s)."""
        buf = self._bufs.get(topic)  # none once closed
        if (buf is not None and len(fields) == buf.n_fields
                and self._append(topic, buf, t, fields, None)):
            return
        if buf is not None:
            self._drain(topic, buf)
            del self._bufs[topic]
        self.writer.write(topic, t, **fields)
        if not self._closed:
            widths = _numeric_widths(fields)
            if widths is not None:
                self._bufs[topic] = _TopicBuffer(widths)
            if _monotonic() >= self._deadline:
                self.flush()

    def _append(self, topic: str, buf: _TopicBuffer, t: float, fields: dict[str, Any] | None,
                values: tuple[Any, ...] | None) -> bool:
        """Append one message to its topic's rows, its fields by name (``fields``) or in
        the buffer's order (``values``); False, nothing kept, when a field is missing,
        its length differs or a value is not a number (the writer's to name)."""
        rows = buf.rows
        try:
            rows.append(t)
            i = 0
            for key, w, shape in buf.spec:
                # same count and every key present: the same fields
                v = fields[key] if values is None else values[i]  # type: ignore[index]
                i += 1
                if w:
                    if type(v) is _NDARRAY:
                        if v.shape != shape:
                            raise ValueError
                        dt = v.dtype
                        if dt is _F8 or dt == _F8:  # native float64: its bytes (C order)
                            rows.frombytes(v.tobytes())
                        else:
                            rows.extend(v.tolist())
                    elif len(v) != w:
                        raise ValueError
                    else:
                        rows.extend(v)
                elif type(v) in _SCALAR_TYPES:
                    rows.append(v)
                else:
                    raise TypeError
        except (KeyError, TypeError, ValueError, OverflowError):
            del rows[buf.n * buf.row_width:]
            return False
        buf.n += 1
        if buf.n >= self.block:
            self._drain(topic, buf)
        now = _monotonic()
        if self._deadline == math.inf:
            self._deadline = now + self.max_age_s
        elif now >= self._deadline:
            self.flush()
        return True

    def recorder(self, topic: str, names: tuple[str, ...]) -> Callable[..., None]:
        """``rec(t, v1, v2, ...)``: :meth:`write` of ``topic`` with the fields ``names``
        in that order, without building the message when it fits the topic's buffer
        (the same rows, the same checks; anything else goes through :meth:`write`)."""
        bufs, append, write = self._bufs, self._append, self.write

        def rec(t: float, *values: Any) -> None:
            buf = bufs.get(topic)
            if (buf is None or buf.keys != names or len(values) != buf.n_fields
                    or not append(topic, buf, t, None, values)):
                write(topic, t, **dict(zip(names, values, strict=True)))

        return rec

    def write_block(self, topic: str, t: NDArray[np.float64], **fields: Any) -> None:
        """Pass N messages on ``topic`` to the writer (after its buffered ones)."""
        buf = self._bufs.get(topic)
        if buf is not None:
            self._drain(topic, buf)
        self.writer.write_block(topic, t, **fields)

    def _drain(self, topic: str, buf: _TopicBuffer) -> None:
        if buf.n:
            t, cols = buf.take()
            self.writer.write_block(topic, t, **cols)

    def _drain_all(self) -> None:
        for topic, buf in self._bufs.items():
            self._drain(topic, buf)
        self._deadline = math.inf

    def flush(self) -> None:
        """Hand every buffered message to the writer, then flush it."""
        self._drain_all()
        self.writer.flush()

    def close(self) -> None:
        """Hand every buffered message to the writer and close it (idempotent)."""
        if self._closed:
            return
        try:
            self._drain_all()
        finally:
            self._closed = True
            self._bufs.clear()
            self.writer.close()

    def __getattr__(self, name: str) -> Any:
        # the writer's own attributes (path, encoding, ...) through the sink
        if name == "writer":
            raise AttributeError(name)
        return getattr(self.writer, name)

    def __enter__(self) -> BatchingSink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def recorder(log: Any, topic: str, *names: str) -> Callable[..., None]:
    """A writer of ``topic``'s messages on ``log`` with the fields ``names`` in order:
    ``rec(t, v1, v2, ...)`` is ``log.write(topic, t, name1=v1, name2=v2, ...)``, faster
    on a sink that has its own (:meth:`BatchingSink.recorder`: the values appended to the
    topic's rows, no message built); on any other sink that call itself."""
    rec = getattr(log, "recorder", None)
    if rec is not None:  # a sink's own (BatchingSink.recorder)
        return rec(topic, names)

    def write(t: float, *values: Any) -> None:
        log.write(topic, t, **dict(zip(names, values, strict=True)))

    return write


class Recorders:
    """A station's recorders (:func:`recorder`), one a topic, made again whenever the
    station's log is another object."""

    __slots__ = ("_log", "_recs")

    def __init__(self) -> None:
        self._log: Any = None
        self._recs: dict[str, Callable[..., None]] = {}

    def get(self, log: Any, topic: str, *names: str) -> Callable[..., None]:
        """The recorder of ``topic`` (fields ``names``) on ``log``."""
        if log is not self._log:
            self._log = log
            self._recs = {}
        rec = self._recs.get(topic)
        if rec is None:
            rec = self._recs[topic] = recorder(log, topic, *names)
        return rec
