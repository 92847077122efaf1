"""Find, parse and validate machine description files.

Errors name the file, the field (as a dotted path, list items by index) and the value, and
nothing is returned half-loaded: a description either validates whole or raises
:class:`MachineError`.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from hydrohaptic.machines.schema import MachineSpec
from hydrohaptic.tomlfile import read_toml


class MachineError(ValueError):
    """A machine description could not be found, parsed or validated."""


def available_machines() -> list[str]:
    """Names of the machine descriptions bundled with hydrohaptic."""
    root = resources.files("hydrohaptic.machines")
    return sorted(p.name[: -len(".toml")] for p in root.iterdir() if p.name.endswith(".toml"))


def machine_path(name_or_path: str | Path) -> Path:
    """Path of a bundled machine (by name) or of a TOML file.

    Raises
    ------
    MachineError
        If neither a bundled name nor an existing file.
    """
    p = Path(name_or_path)
    try:
        is_path = p.suffix == ".toml" or p.exists()
        if is_path and not p.is_file():
            raise MachineError(f"{p}: no such machine description file")
    except (OSError, ValueError) as exc:  # a name too long, a NUL byte
        if isinstance(exc, MachineError):
            raise
        raise MachineError(f"{str(p)[:80]!r}: not a machine name or file: {exc}") from None
    if is_path:
        return p
    name = str(name_or_path)
    if name in available_machines():
        return Path(str(resources.files("hydrohaptic.machines").joinpath(f"{name}.toml")))
    raise MachineError(
        f"unknown machine {name!r}: bundled machines are {', '.join(available_machines())}, "
        "or give a path to a .toml file"
    )


def _field_path(loc: tuple[Any, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out or "(top level)"


#: Longest value shown in an error message, characters.
_MAX_SHOWN = 60
#: Largest description file read, bytes (the bundled ones are under 10 kB).
MAX_FILE_BYTES = 1 << 20


def format_validation_error(source: str, err: ValidationError) -> str:
    """One line per problem: ``file: field: message (value: ...)``."""
    lines = []
    for e in err.errors():
        loc = tuple(e["loc"])
        field = _field_path(loc)
        msg = e["msg"]
        if e["type"] == "extra_forbidden":
            msg = "unknown key"
        value = e.get("input")
        text = repr(value)
        if len(text) > _MAX_SHOWN:  # a 400-digit number stays on one readable line
            text = text[:_MAX_SHOWN] + f"... ({len(text)} characters)"
        shown = "" if e["type"] == "missing" else f" (value: {text})"
        if isinstance(value, dict) and e["type"] != "extra_forbidden":
            shown = ""
        lines.append(f"{source}: {field}: {msg}{shown}")
    return "\n".join(lines)


def load_spec(name_or_path: str | Path) -> tuple[MachineSpec, Path]:
    """Parse and validate a machine description.

    Parameters
    ----------
    name_or_path : str or Path
        A bundled machine name (see :func:`available_machines`) or a TOML file.

    Returns
    -------
    (MachineSpec, Path)

    Raises
    ------
    MachineError
        Naming the file, the field and the value of every problem found.
    """
    path = machine_path(name_or_path)
    try:
        data = read_toml(path, "a machine description", hint="; save the file as UTF-8",
                         max_bytes=MAX_FILE_BYTES)
    except ValueError as exc:
        raise MachineError(str(exc)) from None
    try:
        spec = MachineSpec.model_validate(data)
    except ValidationError as exc:
        raise MachineError(format_validation_error(str(path), exc)) from None
    return spec, path
