"""``hydrohaptic identify`` and ``hydrohaptic estimate``.

``identify LOG`` writes the parameters beside the log (``LOG.params.toml``: ``run.mcap`` ->
``run.params.toml``, or ``--out``), ``estimate LOG --params P.toml`` reads them and writes
``LOG.estimate.mcap`` beside its log (or ``--out``); the format is described in
:mod:`hydrohaptic.estimation.params`.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import typer

from hydrohaptic.datalog.mcap_log import LogError
from hydrohaptic.estimation.identification import MODELS
from hydrohaptic.estimation.params import params_toml, read_params

__all__ = ["estimate", "identify"]

JsonOpt = Annotated[bool, typer.Option("--json", help="Print machine-readable JSON.")]


def _fail(message: str) -> None:
    from hydrohaptic.cliutil import fail

    fail(message)


def _beside(log: Path, suffix: str) -> Path:
    """The default output of a command on ``log``: beside it, ``run.mcap`` ->
    ``run<suffix>``."""
    return log.with_name(log.stem + suffix)


def _check_log(log: Path) -> None:
    """One-line refusal of a LOG argument that is a folder or missing."""
    if log.is_dir():
        _fail(f"LOG {log}: is a folder, not an MCAP log file")
    if not log.exists():
        _fail(f"LOG {log}: no such log file")


#: Most ``--noise-draws``: the spread of a standard deviation from n draws is about
#: 1/sqrt(2 (n - 1)) of it (2.2 % at 1000); more draws only take longer (~20 ms each on a
#: 30 s log, proportional to the log's length).
MAX_NOISE_DRAWS = 1000


def _check_out(out: Path, *inputs: Path) -> None:
    """One error line for an ``--out`` file that is a folder, in a folder that does not
    exist (before any work: a folder was a traceback, or a ``.part`` file left behind) or
    one of the command's ``inputs`` (it was overwritten: the log replaced by its output)."""
    from hydrohaptic.cliutil import out_file_arg

    out_file_arg(out, "--out")
    for path in inputs:
        if out.resolve() == path.resolve():
            _fail(f"--out {out}: is the input file {path}; give another file name")


def _warn(message: str) -> None:
    sys.stderr.write(f"warning: {message}\n")


def _recovered(samples: Any) -> str:
    r = samples.recovered or {}
    t = r.get("t_last_s")
    return (f"{r.get('messages')} messages up to t = "
            f"{'?' if t is None else format(t, '.3f')} s recovered of {r.get('file_bytes')} "
            "bytes")


def _log_checks(log: Path, samples: Any, doc: dict[str, Any]) -> None:
    """Warn (stderr) of a truncated log and of left-out samples; record both in ``doc``."""
    from hydrohaptic.estimation.pipeline import rejected_text

    doc["truncated"] = bool(samples.truncated)
    if samples.truncated:
        doc["recovered"] = samples.recovered
        _warn(f"{log}: truncated log (no MCAP footer: its writer was killed or the file was "
              f"cut); using the {len(samples.t)} samples of its complete chunks "
              f"({_recovered(samples)})")
    doc["rejected_samples"] = {k: v for k, v in samples.rejected.items() if k != "first"}
    text = rejected_text(samples)
    if text is not None:
        _warn(f"{log}: {text}")


def _write_atomic(path: Path, data: str | bytes) -> None:
    tmp = path.with_name(path.name + ".part")
    if isinstance(data, str):
        tmp.write_text(data)
    else:
        tmp.write_bytes(data)
    tmp.replace(path)


def identify(
    log: Annotated[Path, typer.Argument(help="Run log (MCAP) with joint state and pressures.")],
    model: Annotated[str, typer.Option(help="gravity | seed000 | dynamic | dynamic+friction")]
    = "dynamic+friction",
    out: Annotated[Path | None, typer.Option(
        help="Write the parameters to this TOML file (default: beside the log, run.mcap -> "
             "run.params.toml).")] = None,
    noise_draws: Annotated[int, typer.Option(
        help="Monte Carlo copies for std_noise, the sensors' share of the uncertainty "
             "(0: leave it out)")] = 20,
    as_json: JsonOpt = False,
) -> None:
    """Identify the arm's model from a log (static samples for the gravity models).

    In the output, std is the robust standard error (model error included, as if random);
    with --noise-draws > 0, std_noise is the part the declared sensor errors alone give
    (what re-running the same trajectory would scatter by)."""
    from hydrohaptic.estimation.pipeline import identify_samples, load_samples, noise_std

    if model not in MODELS:
        _fail(f"--model must be one of {', '.join(MODELS)}; got {model!r}")
    if noise_draws != 0 and not 2 <= noise_draws <= MAX_NOISE_DRAWS:
        _fail(f"--noise-draws must be 0 or 2..{MAX_NOISE_DRAWS}; got {noise_draws}")
    _check_log(log)
    if out is None:
        out = _beside(log, ".params.toml")
    _check_out(out, log)
    checks: dict[str, Any] = {}
    try:
        samples = load_samples(log)
        _log_checks(log, samples, checks)
        v_moving = 0.005 if model == "dynamic+friction" else 0.0
        ident = identify_samples(samples, model, v_moving=v_moving, qd_static=0.03,
                                 qdd_static=0.1)
        if noise_draws:
            sn = noise_std(samples, model, draws=noise_draws, v_moving=v_moving,
                           qd_static=0.03, qdd_static=0.1)
            ident.extra["std_noise"] = dict(zip(ident.names, map(float, sn), strict=True))
    except (LogError, ValueError) as exc:
        _fail(str(exc))
        raise  # unreachable
    _write_atomic(out, params_toml(ident))
    doc = ident.as_dict()
    doc["out"] = str(out)
    doc.update(checks)
    if as_json:
        sys.stdout.write(json.dumps(doc, indent=2) + "\n")
        return
    typer.echo(f"{ident.model} on {ident.machine}: {len(ident.params)} parameters, "
               f"cond {ident.cond:.4g}, {ident.n_samples} samples -> {out}")
    from hydrohaptic.estimation.params import param_bound

    for n, p, s in zip(ident.names, ident.params, ident.std, strict=True):
        typer.echo(f"  {n:>16s} = {p: .6g} +/- {s:.3g} {param_bound(n)[1]}")


def estimate(
    log: Annotated[Path, typer.Argument(help="Run log (MCAP) with joint state and pressures.")],
    params: Annotated[Path, typer.Option(
        help="Parameter file of 'hydrohaptic identify' (e.g. run.params.toml).")],
    out: Annotated[Path | None, typer.Option(
        help="Write the estimate log (MCAP) here (default: beside the log, press.mcap -> "
             "press.estimate.mcap).")] = None,
    allow_truncated: Annotated[bool, typer.Option(
        "--allow-truncated", help="Estimate from what a truncated log (no MCAP footer) "
        "holds instead of refusing it.")] = False,
    as_json: JsonOpt = False,
) -> None:
    """Estimate the endpoint force of a run from its pressures; compare with truth.

    A truncated log (its writer killed, the file cut) is refused unless
    --allow-truncated; samples with non-physical values are left out and counted."""
    from hydrohaptic.datalog import LogWriter
    from hydrohaptic.estimation.pipeline import error_summary, estimate_samples, load_samples

    _check_log(log)
    if out is None:
        out = _beside(log, ".estimate.mcap")
    _check_out(out, log, params)
    checks: dict[str, Any] = {}
    try:
        ident = read_params(params)
        samples = load_samples(log)
        if samples.truncated and not allow_truncated:
            _fail(f"{log}: truncated log (no MCAP footer: its writer was killed or the file "
                  f"was cut; {_recovered(samples)}); --allow-truncated estimates from what "
                  "was recovered")
        _log_checks(log, samples, checks)
        est = estimate_samples(samples, ident)
    except (LogError, ValueError) as exc:
        _fail(str(exc))
        raise  # unreachable
    tmp = out.with_name(out.name + ".part")
    meta = dict(samples.metadata)
    meta.update({"estimate_of": str(log), "params": str(params), "model": ident.model,
                 "tare_force_N": est.force_offset.tolist()})
    try:
        with LogWriter(tmp, meta) as w:
            stopped = False
            ends = np.asarray(est.at_end_stop if est.at_end_stop is not None
                              else np.isnan(est.F_end_B).any(axis=1), dtype=bool)
            for k in range(len(est.t)):
                at_end = bool(ends[k])
                if at_end != stopped:  # no estimate while a joint sits at its end stop
                    w.write("/runtime/events", float(est.t[k]),
                            kind="end_stop" if at_end else "end_stop_cleared",
                            detail="a joint is at a limit: no endpoint estimate" if at_end
                            else "joints clear of their limits")
                    stopped = at_end
                if not at_end and np.isfinite(est.F_end_B[k]).all():
                    w.write("/estimate/endpoint_force", float(est.t[k]), f=est.F_end_B[k])
                if samples.F_true_B is not None:
                    w.write("/truth/endpoint_force", float(est.t[k]), f=samples.F_true_B[k])
        tmp.replace(out)
    finally:
        tmp.unlink(missing_ok=True)
    doc: dict[str, Any] = {"log": str(log), "params": str(params), "out": str(out),
                           "model": ident.model, "samples": int(len(est.t)),
                           "tare_force_N": est.force_offset.tolist(), "truth": False,
                           **checks}
    if samples.F_true_B is not None:
        doc["truth"] = True
        doc.update(error_summary(est, samples.F_true_B))
    if as_json:
        sys.stdout.write(json.dumps(doc, indent=2) + "\n")
        return
    line = f"{len(est.t)} estimates ({ident.model}) -> {out}"
    if doc["truth"]:
        line += (f"; RMS error {doc['rms_error_N']:.0f} N (in contact "
                 f"{doc['rms_error_contact_N'] or float('nan'):.0f} N, peak force "
                 f"{doc['peak_force_N']:.0f} N)")
    typer.echo(line)
