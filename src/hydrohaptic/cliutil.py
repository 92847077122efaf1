"""Helpers of the command-line modules: one error style, the bound on ``--duration`` and
plain progress.

Every command reports bad input the same way: one line ``error: ...`` on stderr naming
the option and the value, exit code 2 (:func:`fail` in the command modules, :func:`run_app`
for what the argument parser itself refuses: an unknown option, a missing argument, a
value of the wrong type). Imports nothing of hydrohaptic, so that every command module can
use it.

>>> one_line("bad value\\n  in line 3")
'bad value; in line 3'

>>> check_duration(10.0)
10.0
>>> check_duration(1e9)
Traceback (most recent call last):
...
ValueError: --duration must be > 0 s and at most 86400 s (1 day), got 1e+09

>>> split_list("a, b", "--schemes")
['a', 'b']
>>> split_list("1,,2", "--gains")
Traceback (most recent call last):
...
ValueError: --gains '1,,2': item 2 is empty (give comma-separated values)
"""

from __future__ import annotations

import math
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn, TextIO

#: Exit code of every refused input on the command line.
EXIT_BAD_INPUT = 2

#: Longest ``--duration`` a command takes, s: one day (of simulated time for ``simulate``
#: and ``sweep``, of run time for the stations and the view). A run that long at the 1 kHz
#: plant rate is 86.4 million steps; beyond it, a typo (``1e9``) is the likelier reason.
MAX_DURATION = 86400.0


def one_line(text: str) -> str:
    """``text`` on one line: its lines stripped and joined with ``; ``."""
    return "; ".join(part.strip() for part in str(text).splitlines() if part.strip())


def error_line(message: str) -> str:
    """The line a refused input prints: ``error: MESSAGE`` (one line, no markup)."""
    return f"error: {one_line(message)}"


def fail(message: str) -> NoReturn:
    """Print ``error: MESSAGE`` on one line to stderr and exit with code 2.

    The one way a command refuses its input (raises ``typer.Exit(2)``: typer's runner
    and :func:`run_app` both turn it into the exit code)."""
    import typer

    sys.stderr.write(error_line(message) + "\n")
    sys.stderr.flush()
    raise typer.Exit(code=EXIT_BAD_INPUT)


def run_app(app: Any, args: Sequence[str] | None = None, prog_name: str = "hydrohaptic") -> int:
    """Run a typer application and return its exit code, with the parser's own refusals
    (unknown option or command, missing argument, a value typer cannot convert, a
    ``typer.BadParameter``) printed as one :func:`error_line` and exit code 2 instead of
    click's multi-line usage box.

    Parameters
    ----------
    app : typer.Typer
    args : sequence of str, optional
        The command line after the program name (default ``sys.argv[1:]``).
    prog_name : str
        Program name in help texts.

    Returns
    -------
    int
        0 on success (``--help``, ``--version`` included), 2 for refused input (an
        OSError out of a command included: a folder that cannot be made, a port in use),
        a command's own ``typer.Exit`` code otherwise.
    """
    import typer

    try:
        rv = app(args=None if args is None else list(args), prog_name=prog_name,
                 standalone_mode=False)
    except typer.Exit as exc:
        return int(exc.exit_code)
    except typer.Abort:
        sys.stderr.write("error: aborted\n")
        return 1
    except typer.TyperException as exc:  # click's ClickException and its usage errors
        ctx = getattr(exc, "ctx", None)
        if type(exc).__name__ == "NoArgsIsHelpError" and ctx is not None:
            sys.stdout.write(ctx.get_help() + "\n")  # a bare command: its help
            return 0
        message = exc.format_message() if hasattr(exc, "format_message") else str(exc)
        given = _given_value(sys.argv[1:] if args is None else list(args),
                             getattr(getattr(exc, "param", None), "opts", None) or ())
        if given is not None and repr(given) not in message:
            # typer's "Input should be a valid integer" does not say what was given
            message = f"{message.rstrip('.')}, got {given!r}"
        where = f" (see '{ctx.command_path} --help')" if ctx is not None else ""
        sys.stderr.write(error_line(message.rstrip(".")) + where + "\n")
        return EXIT_BAD_INPUT
    except OSError as exc:  # a path or port of the command line the system refuses
        sys.stderr.write(error_line(str(exc)) + "\n")
        return EXIT_BAD_INPUT
    return rv if isinstance(rv, int) else 0


def _given_value(args: Sequence[str], opts: Sequence[str]) -> str | None:
    """The value given on the command line ``args`` to the option named ``opts`` (the last
    one given, as the parser takes it: ``--opt VALUE`` or ``--opt=VALUE``); None if none.

    >>> _given_value(["sweep", "--workers", "abc"], ["--workers"])
    'abc'
    >>> _given_value(["view", "--port=x"], ["--port"]), _given_value(["view"], ["--port"])
    ('x', None)
    """
    found = None
    for k, token in enumerate(args):
        for opt in opts:
            if not opt.startswith("-"):
                continue
            if token == opt and k + 1 < len(args):
                found = args[k + 1]
            elif token.startswith(opt + "="):
                found = token[len(opt) + 1:]
    return found


def check_duration(value: float, option: str = "--duration") -> float:
    """``value`` if it is in (0, ``MAX_DURATION``] s, else ValueError naming ``option`` and
    the bound."""
    if not (math.isfinite(value) and 0.0 < value <= MAX_DURATION):
        raise ValueError(f"{option} must be > 0 s and at most {MAX_DURATION:.0f} s (1 day), "
                         f"got {value:g}")
    return float(value)


#: Most worker processes a command starts per CPU core of this host (``--workers``):
#: each is a spawned Python process (a Dask worker, 1-2 s to start, ~100 MB); beyond a few
#: per core they only compete, and thousands exhaust the open files and memory.
MAX_WORKERS_PER_CPU = 4


def max_workers() -> int:
    """The most ``--workers`` a command takes on this host: :data:`MAX_WORKERS_PER_CPU`
    per CPU core."""
    return MAX_WORKERS_PER_CPU * (os.cpu_count() or 1)


def check_workers(value: int, option: str = "--workers") -> int:
    """``value`` if it is in 1..:func:`max_workers`, else ValueError naming ``option``."""
    limit = max_workers()
    if not 1 <= value <= limit:
        raise ValueError(f"{option} must be 1..{limit} ({MAX_WORKERS_PER_CPU} per CPU core of "
                         f"this host), got {value}")
    return int(value)


def split_list(text: str, option: str) -> list[str]:
    """The comma-separated items of ``text``, stripped; ValueError naming ``option`` for an
    empty list or an empty item (``1,,2``, ``a,``: a typo, not a shorter list)."""
    items = [part.strip() for part in text.split(",")]
    if not any(items):
        raise ValueError(f"{option} is empty, got {text!r}")
    for k, item in enumerate(items, start=1):
        if not item:
            raise ValueError(f"{option} {text!r}: item {k} is empty (give comma-separated "
                             "values)")
        if item in items[:k - 1]:  # the same cell, trial block or CPU twice: a typo
            raise ValueError(f"{option} {text!r}: {item!r} is given twice")
    return items


def split_floats(text: str, option: str) -> list[float]:
    """The comma-separated numbers of ``text`` (:func:`split_list`); ValueError naming
    ``option`` and the item that is not a number."""
    values: list[float] = []
    for item in split_list(text, option):
        try:
            value = float(item)
        except ValueError:
            raise ValueError(f"{option} must be comma-separated numbers, got {item!r} in "
                             f"{text!r}") from None
        if value in values:  # 1 and 1.0: the same value twice
            raise ValueError(f"{option} {text!r}: {value:g} is given twice")
        values.append(value)
    return values


def check_out_folder(path: Path, option: str = "--out") -> bool:
    """Refuse (ValueError naming ``option``) an output folder that is an existing file, or
    that sits under a file; True if the folder exists already (a resumed run), False if
    the command will make it (and should remove it again if it fails before writing)."""
    if path.exists() and not path.is_dir():
        raise ValueError(f"{option} {path}: is a file, not a folder")
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise ValueError(f"{option} {path}: {parent} is a file, not a folder")
            if not path.exists() and not os.access(parent, os.W_OK | os.X_OK):
                raise ValueError(f"{option} {path}: folder {parent} is not writable")
            break
    if path.is_dir() and not os.access(path, os.W_OK | os.X_OK):
        raise ValueError(f"{option} {path}: folder is not writable")
    return path.is_dir()


def check_out_file(path: Path, option: str = "--out") -> Path:
    """Refuse (ValueError naming ``option``) an output file that is a folder or whose
    folder does not exist; ``path`` otherwise."""
    if path.is_dir() or not path.name or path.name in (".", ".."):
        raise ValueError(f"{option} {path}: is a folder, not a file")
    if not path.parent.is_dir():
        what = "is a file, not a folder" if path.parent.exists() else "does not exist"
        raise ValueError(f"{option} {path}: folder {path.parent} {what}")
    if not os.access(path.parent, os.W_OK | os.X_OK):
        raise ValueError(f"{option} {path}: folder {path.parent} is not writable")
    return path


def out_file_arg(path: Path, option: str) -> Path:
    """:func:`check_out_file` for a command's option: ``path``, or the refusal's one line
    and exit 2 (:func:`fail`)."""
    try:
        return check_out_file(path, option)
    except ValueError as exc:
        fail(str(exc))


def remove_empty_folder(path: Path) -> None:
    """Remove ``path`` (and nothing else) if it is an empty folder: what a refused command
    made before it failed."""
    try:
        path.rmdir()
    except OSError:
        pass


class PlainProgress:
    """Progress as plain lines, for output that is not a terminal (where rich's bar is off).

    A line ``LABEL: 40 % (4 of 10 s, 12 s elapsed)`` goes to ``stream`` each time another
    ``step`` of the total is done, once the run has taken ``min_wall`` s of wall time (a
    short run prints nothing), the last one at 100 %.

    Parameters
    ----------
    label : str
    total : float
        What :meth:`update` counts up to (> 0).
    unit : str
        Of the total (``"s"``, ``"cells"``); appended to the counts.
    enabled : bool
        False: prints nothing (``--json`` output, a terminal with rich's bar).
    step : float
        Fraction of the total between lines.
    min_wall : float
        Wall time before the first line, s.
    stream : text stream, optional
        Default ``sys.stderr``.
    clock : callable, optional
        Wall clock, s (tests).

    Example
    -------
    >>> import io
    >>> out = io.StringIO()
    >>> now = iter([0.0, 5.0, 6.0, 7.0]).__next__
    >>> p = PlainProgress("simulating", 10.0, "s", stream=out, clock=now)
    >>> p.update(5.0); p.update(10.0)
    >>> print(out.getvalue(), end="")
    simulating: 50 % (5 of 10 s, 5 s elapsed)
    simulating: 100 % (10 of 10 s, 6 s elapsed)
    """

    def __init__(self, label: str, total: float, unit: str = "", *, enabled: bool = True,
                 step: float = 0.1, min_wall: float = 3.0, stream: TextIO | None = None,
                 clock: object = None) -> None:
        self.label = label
        self.total = float(total)
        self.unit = unit
        self.enabled = bool(enabled) and self.total > 0.0
        self.step = float(step)
        self.min_wall = float(min_wall)
        self.stream = stream
        self._clock = clock if callable(clock) else time.monotonic
        self._t0 = float(self._clock())
        self._next = self.step
        self.lines = 0

    def update(self, done: float) -> None:
        """``done`` of the total is done."""
        if not self.enabled:
            return
        frac = done / self.total
        if frac < self._next - 1e-12 and frac < 1.0:
            return
        elapsed = float(self._clock()) - self._t0
        self._next = (math.floor(frac / self.step + 1e-9) + 1) * self.step
        if elapsed < self.min_wall:
            return
        unit = f" {self.unit}" if self.unit else ""
        stream = self.stream if self.stream is not None else sys.stderr
        stream.write(f"{self.label}: {min(frac, 1.0) * 100:.0f} % ({done:g} of "
                     f"{self.total:g}{unit}, {elapsed:.0f} s elapsed)\n")
        stream.flush()
        self.lines += 1
        if frac >= 1.0:
            self.enabled = False
