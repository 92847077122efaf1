"""Reading a TOML file a user gives (a machine description, a PARAMS file): one-line
errors that name the file, nothing half-read.

Example
-------
>>> import tempfile, pathlib
>>> p = pathlib.Path(tempfile.mkdtemp()) / "bad.toml"
>>> _ = p.write_bytes(b"name = 'caf\\xe9'")
>>> try:
...     read_toml(p, "a machine description")
... except ValueError as exc:
...     print(str(exc).split(": ", 1)[1])
not UTF-8 text (byte 11: b'\\xe9')
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

#: Largest file read, bytes (a description or parameter file is a few kB).
MAX_FILE_BYTES = 1 << 20


def read_toml(path: Path, what: str, *, hint: str = "",
              max_bytes: int = MAX_FILE_BYTES) -> dict[str, Any]:
    """The TOML document in ``path``.

    Parameters
    ----------
    path : Path
    what : str
        What the file is, for the messages ("a machine description").
    hint : str
        Appended to the not-UTF-8 message (e.g. "; save the file as UTF-8").
    max_bytes : int
        Larger files are refused.

    Raises
    ------
    ValueError
        One line starting with the path: too large, not UTF-8 (the first bad byte), not
        valid TOML (the parser's message, or nested too deeply), cannot read.
    """
    try:
        with open(path, "rb") as fh:
            # at most one byte past the bound: a device or a pipe (/dev/zero) never ends
            raw = fh.read(max_bytes + 1)
        if len(raw) > max_bytes:
            size = path.stat().st_size if path.is_file() else 0
            count = f"{size} bytes is" if size > max_bytes else f"more than {max_bytes} bytes is"
            raise ValueError(f"{path}: {count} too large for {what} (at most {max_bytes})")
        return tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path}: not UTF-8 text (byte {exc.start}: "
                         f"{raw[exc.start:exc.start + 1]!r}){hint}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{path}: not valid TOML: {exc}") from None
    except RecursionError:
        raise ValueError(f"{path}: not valid TOML: nested too deeply") from None
    except OSError as exc:
        raise ValueError(f"{path}: cannot read: {exc}") from None
