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
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from hydrohaptic.estimation.identification import MODELS, Identification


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


def read_params(path: Path) -> Identification:
    """Read PARAMS.toml. Raises ValueError naming the file and the field."""
    if not path.is_file():
        raise ValueError(f"{path}: no such parameter file")
    try:
        doc = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: not valid TOML: {exc}") from None
    try:
        head = doc["model"]
        model = head["model"]
        if model not in MODELS:
            raise ValueError(f"{path}: model.model must be one of {', '.join(MODELS)}, "
                             f"got {model!r}")
        params = doc["params"]
        std = doc.get("std", {})
        names = tuple(params)
        return Identification(
            machine=str(head["machine"]), model=model, names=names,
            params=np.array([float(params[n]) for n in names]),
            std=np.array([float(std.get(n, float("nan"))) for n in names]),
            cond=float(head.get("cond", float("nan"))),
            residual_rms={k: float(v) for k, v in doc.get("residual_rms_Nm", {}).items()},
            n_samples=int(head.get("n_samples", 0)), offsets=bool(head.get("offsets", False)),
            actuator_names=tuple(head.get("actuators", ())))
    except KeyError as exc:
        raise ValueError(f"{path}: missing field {exc.args[0]!r}") from None
    except (TypeError, ValueError) as exc:
        if str(exc).startswith(str(path)):
            raise
        raise ValueError(f"{path}: bad value: {exc}") from None
