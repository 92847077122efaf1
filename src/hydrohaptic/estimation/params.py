"""PARAMS.toml: an identified model as a file (:func:`params_toml`, :func:`read_params`).

Written by ``hydrohaptic identify``, read by ``hydrohaptic estimate`` and by everything
that takes a ``params`` file; plain TOML, read with tomllib::

    # hydrohaptic identified model
    [model]
    machine = "excavator-20t"     # machine description the parameters belong to
    model = "dynamic+friction"     # gravity | seed000 | dynamic | dynamic+friction
    offsets = true                 # last parameters are per-actuator force offsets F_0, N
    actuators = ["swing", "boom", "stick", "bucket"]
    cond = 620.0                   # condition number of the weighted, column-scaled regressor
    n_samples = 12001
    [params]                       # SI: kg m (rho_G, MX_R, MZ_R), kg m^2 (ZZ_R), N m (a-d),
    "boom.ZZ_R" = 1.2e5            # N (F_c, F_0), N s/m (b)
    [std]                          # standard errors, same units
    [std_noise]                    # the sensors' share of them (identify --noise-draws)
    [residual_rms_Nm]              # fit residual per joint, N m
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from hydrohaptic.estimation.identification import MODELS, Identification
from hydrohaptic.machines.schema import (
    MAX_FORCE,
    MAX_GRAVITY,
    MAX_LENGTH,
    MAX_MASS,
    MAX_TORQUE,
    MAX_VISCOUS,
)
from hydrohaptic.tomlfile import read_toml


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("nan" if math.isnan(v) else
                                                ("inf" if v > 0 else "-inf"))
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def params_toml(ident: Identification) -> str:
    """PARAMS.toml text of an identification (see the module docstring)."""
    lines = ["# hydrohaptic identified model (SI units; see docs/estimation.md)", "[model]"]
    head = {"machine": ident.machine, "model": ident.model, "offsets": ident.offsets,
            "actuators": list(ident.actuator_names), "cond": float(ident.cond),
            "n_samples": int(ident.n_samples)}
    lines += [f"{k} = {_toml_value(v)}" for k, v in head.items()]
    sections: list[tuple[str, Any]] = [("params", ident.params), ("std", ident.std)]
    if isinstance(ident.extra.get("std_noise"), dict):
        sections.append(("std_noise", [ident.extra["std_noise"][n] for n in ident.names]))
    for section, values in sections:
        lines.append(f"[{section}]")
        lines += [f"{json.dumps(n)} = {_toml_value(float(x))}"
                  for n, x in zip(ident.names, values, strict=True)]
    lines.append("[residual_rms_Nm]")
    lines += [f"{json.dumps(k)} = {_toml_value(float(v))}" for k, v in ident.residual_rms.items()]
    return "\n".join(lines) + "\n"


#: Largest PARAMS.toml read, bytes (a five-joint model's file is about 3 kB).
MAX_FILE_BYTES = 1 << 20
#: Most parameters in a file (a five-joint dynamic+friction model with offsets has 30).
MAX_PARAMS = 1000
#: Most samples a file may claim (``model.n_samples``): a year at 1 kHz.
MAX_SAMPLES = 10**12

# Physical bound |x| on a parameter by its name's suffix (``"boom.ZZ_R"`` -> ``ZZ_R``; seed
# 000's ``a``..``d`` have no link): what the largest machine a description may hold could
# give (:mod:`hydrohaptic.machines.schema`: 1000 t, 100 m, 30 m/s^2, 1e8 N, 1e9 N m), so no
# real identification comes near them, while 1e308 or inf is refused before it reaches a
# station's tare (issue 15).
_FIRST_MOMENT = (MAX_MASS * MAX_LENGTH, "kg m")
_PARAM_BOUNDS: dict[str, tuple[float, str]] = {
    "rho_x": _FIRST_MOMENT, "rho_z": _FIRST_MOMENT, "MX_R": _FIRST_MOMENT,
    "MZ_R": _FIRST_MOMENT,
    "ZZ_R": (MAX_MASS * MAX_LENGTH**2, "kg m^2"),
    "F_c": (max(MAX_FORCE, MAX_TORQUE), "N (N m for a motor)"),
    "F_0": (max(MAX_FORCE, MAX_TORQUE), "N (N m for a motor)"),
    "b": (MAX_VISCOUS, "N s/m (N m s/rad for a motor)"),
}
_TORQUE = (MAX_MASS * MAX_GRAVITY * MAX_LENGTH, "N m")  # seed 000's a..d: gravity torques
#: Bound of a name the table does not know (SI units), and of the residuals (N m).
_ANY = (MAX_MASS * MAX_LENGTH**2, "SI units")


def param_bound(name: str) -> tuple[float, str]:
    """Physical bound ``|x| <=`` of the parameter ``name`` and its unit (see
    :func:`read_params`)."""
    if "." not in name:
        return _TORQUE if name in ("a", "b", "c", "d") else _ANY
    return _PARAM_BOUNDS.get(name.rsplit(".", 1)[1], _ANY)


def _number(where: str, v: Any, bound: float, unit: str, *, nan_ok: bool = False,
            nonneg: bool = False) -> float:
    """A TOML number (int or float, not a bool) that is finite (NaN where ``nan_ok``), of
    magnitude at most ``bound`` and, with ``nonneg``, not negative; else ValueError naming
    ``where``."""
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise ValueError(f"{where}: must be a number, got {type(v).__name__} {v!r:.40}")
    try:
        x = float(v)
    except OverflowError:
        raise ValueError(f"{where}: {str(v)[:20]}... ({len(str(v))} digits) is beyond the "
                         f"physical bound {bound:.3g} {unit}") from None
    if math.isnan(x):
        if nan_ok:
            return x
        raise ValueError(f"{where}: must be finite, got nan")
    if math.isinf(x):
        raise ValueError(f"{where}: must be finite, got {x!r}")
    if nonneg and x < 0.0:
        raise ValueError(f"{where}: must be >= 0, got {x!r}")
    if abs(x) > bound:
        raise ValueError(f"{where}: {x!r} is beyond the physical bound |x| <= {bound:.3g} "
                         f"{unit}")
    return x


def _table(doc: dict[str, Any], key: str, required: bool = True) -> dict[str, Any]:
    if key not in doc:
        if required:
            raise KeyError(key)
        return {}
    v = doc[key]
    if not isinstance(v, dict):
        raise ValueError(f"{key}: must be a table, got {type(v).__name__}")
    return v


def read_params(path: Path) -> Identification:
    """Read PARAMS.toml.

    Every value is checked: ``model.model`` one of ``MODELS``, ``model.machine`` a string,
    ``model.offsets`` a boolean, ``model.actuators`` a list of strings, ``model.n_samples``
    an integer in 0..1e12, ``model.cond`` a number >= 1 (or NaN); each ``params`` value a
    finite number within the physical bound of its kind (:func:`param_bound`: 1e8 kg m for
    first moments, 1e10 kg m^2, 1e9 N or N m, 1e9 N s/m, seed 000's a..d 3e9 N m), each
    ``std`` the same or NaN (not known) and not negative, each ``residual_rms_Nm`` finite,
    not negative and at most 1e10 N m.

    Raises
    ------
    ValueError
        One line naming the file and the field: no such file, not UTF-8, not TOML, a
        missing field, a value of the wrong type, non-finite or beyond its bound.
    """
    if path.is_dir():
        raise ValueError(f"{path}: is a folder, not a parameter file")
    if not path.is_file():
        raise ValueError(f"{path}: no such parameter file")
    doc = read_toml(path, "a parameter file", max_bytes=MAX_FILE_BYTES)
    try:
        return _identification(doc)
    except KeyError as exc:
        raise ValueError(f"{path}: missing field {exc.args[0]!r}") from None
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{path}: {exc}") from None


def _identification(doc: dict[str, Any]) -> Identification:
    head = _table(doc, "model")
    model = head["model"]
    if not isinstance(model, str) or model not in MODELS:
        raise ValueError(f"model.model: must be one of {', '.join(MODELS)}, got {model!r:.60}")
    machine = head["machine"]
    if not isinstance(machine, str) or not machine:
        raise ValueError(f"model.machine: must be a machine name, got {machine!r:.60}")
    offsets = head.get("offsets", False)
    if not isinstance(offsets, bool):
        raise ValueError(f"model.offsets: must be true or false, got {offsets!r:.40}")
    actuators = head.get("actuators", [])
    if not isinstance(actuators, list) or not all(isinstance(a, str) for a in actuators):
        raise ValueError(f"model.actuators: must be a list of names, got {actuators!r:.60}")
    n_samples = head.get("n_samples", 0)
    if isinstance(n_samples, bool) or not isinstance(n_samples, int) \
            or not 0 <= n_samples <= MAX_SAMPLES:
        raise ValueError(f"model.n_samples: must be an integer in 0..{MAX_SAMPLES}, got "
                         f"{n_samples!r:.40}")
    cond = _number("model.cond", head.get("cond", math.nan), 1e300, "", nan_ok=True)
    if cond < 1.0:
        raise ValueError(f"model.cond: a condition number is >= 1, got {cond!r}")
    params = _table(doc, "params")
    if not params:
        raise ValueError("params: no parameters")
    if len(params) > MAX_PARAMS:
        raise ValueError(f"params: {len(params)} parameters (at most {MAX_PARAMS})")
    std = _table(doc, "std", required=False)
    names = tuple(params)
    values, errors = [], []
    for n in names:
        bound, unit = param_bound(n)
        values.append(_number(f"params.{n}", params[n], bound, unit))
        errors.append(_number(f"std.{n}", std.get(n, math.nan), bound, unit, nan_ok=True,
                              nonneg=True))
    resid = {str(k): _number(f"residual_rms_Nm.{k}", v, _ANY[0], "N m", nonneg=True)
             for k, v in _table(doc, "residual_rms_Nm", required=False).items()}
    return Identification(
        machine=machine, model=model, names=names, params=np.array(values),
        std=np.array(errors), cond=cond, residual_rms=resid, n_samples=n_samples,
        offsets=offsets, actuator_names=tuple(actuators))
