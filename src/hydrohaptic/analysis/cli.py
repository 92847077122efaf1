"""``hydrohaptic stability``: gain bounds of the 1-D teleoperation loops of seed 000."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import typer

from hydrohaptic.analysis.report import GAIN_NAMES, gain_name, stability_report
from hydrohaptic.cliutil import fail as _fail
from hydrohaptic.onedim import OneDimParams, parse_assignment
from hydrohaptic.teleop.registry import scheme_spec

#: Units of a gain that make a product gain dimensionless in that factor.
_NO_UNIT = {"N/N", "m/m", "-", ""}


def gain_unit(scheme: str, name: str) -> str:
    """Unit of the gain ``name`` (a product ``"K_vel*K_for"`` or one gain) from the units
    the scheme declares for its factors (:class:`hydrohaptic.teleop.spec.Gain`): ratios of
    like quantities drop out, ``"-"`` when nothing is left.

    >>> gain_unit("rate-force", "K_vel*K_for"), gain_unit("position-force", "K_pos*K_for")
    ('1/s', '-')
    >>> gain_unit("rate-stiffness", "K_r")
    'N/m/N'
    """
    from hydrohaptic.teleop.registry import schemes

    units = {g.name: g.unit for spec in schemes() for g in spec.gains}  # one unit per name
    units.update({g.name: g.unit for g in scheme_spec(scheme).gains})
    left = [units.get(f, "?") for f in name.split("*")]
    left = [u for u in left if u not in _NO_UNIT]
    return " ".join(left) if left else "-"


def _check_plot(path: Path) -> None:
    """One error line for a ``--plot`` path matplotlib cannot write: a folder, a missing
    folder, no file type or one matplotlib does not know (a traceback before; ``--plot .``
    wrote ``.png``, ``--plot fig`` wrote ``fig.png``)."""
    from matplotlib.backend_bases import FigureCanvasBase

    from hydrohaptic.cliutil import out_file_arg

    out_file_arg(path, "--plot")
    kinds = FigureCanvasBase.get_supported_filetypes()
    if path.suffix.lower().lstrip(".") not in kinds:
        _fail(f"--plot {path}: give a file name ending in .png (or {', '.join(sorted(kinds))}), "
              f"got {path.suffix or 'no file type'!r}")


def _plot(p: OneDimParams, scheme: str, doc: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.0, 4.0))
    law = scheme_spec(scheme).oned
    if scheme_spec(scheme).linear is None and law is not None:
        from hydrohaptic.onedim import simulate

        r = simulate(p, scheme, duration=10.0, x_des=0.006, decimate=10)
        ax.plot(r.t, r.x_m * 1e3, label="x_m [mm]")
        ax.axhline(p.x_db * 1e3, ls="--", c="k", lw=0.8, label="deadband")
        ax.set_xlabel("t [s]")
        ax.set_ylabel("handle position [mm]")
        ax.set_title(f"{scheme}, {law.gain} = {getattr(p, law.gain):g}, "
                     f"delay = {p.delay:g} s")
    else:
        from hydrohaptic.analysis.bounds import max_gain

        delays = np.linspace(0.01, 1.0, 60)
        bounds = [float(max_gain(p.with_(delay=float(d)), scheme)) for d in delays]
        ax.semilogy(delays, bounds, label="bound (Pade)")
        ax.semilogy([p.delay], [doc["gain"]], "o", label="chosen gain")
        ax.set_xlabel("delay [s]")
        ax.set_ylabel(f"max {gain_name(scheme)} [{gain_unit(scheme, gain_name(scheme))}]")
        ax.set_title(f"{scheme}: stable below the curve")
    ax.legend()
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def stability(
    scheme: Annotated[str, typer.Option(
        help="A registered scheme with a linear model or a deadband study: "
             f"{' | '.join(GAIN_NAMES)}, or one a module or a 'hydrohaptic.schemes' "
             "entry point registers.")] = "rate-force",
    delay: Annotated[float | None, typer.Option(help="Machine transport delay [s].")] = None,
    machine: Annotated[str | None, typer.Option(
        help="Start from the parameters of this machine's closed loop (bundled name or "
             "TOML): its scheme gains, maglev handle, subject's hand, valve delay and "
             "spool lag, and --env behind the machine's own compliance at the tool "
             "(C_s); --set and --delay then override.")] = None,
    env: Annotated[str, typer.Option(
        help="With --machine: wall (the plate) or block (rigid).")] = "wall",
    subject: Annotated[str, typer.Option(
        help="With --machine: the simulated subject whose hand holds the handle.")
    ] = "nominal",
    set_: Annotated[list[str] | None, typer.Option(
        "--set", help="Override a parameter, NAME=VALUE (SI units); repeatable.")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print machine-readable JSON.")] = False,
    plot: Annotated[Path | None, typer.Option(help="Write a figure to FILE (PNG).")] = None,
) -> None:
    """Largest stable feedback gain of a scheme in the 1-D model of seed 000 section 3.

    A NAME+passivity scheme is refused: the passivity controller's damping changes with
    the energy it observes, so the linear models and the deadband study have no place for
    it (simulate, trials and sweep run it)."""
    from hydrohaptic.teleop.registry import PASSIVITY_SUFFIX, resolve_scheme

    try:
        base, _ = resolve_scheme(scheme)
        gain_name(base)  # registered, and the analysis applies to it
    except ValueError as exc:
        _fail(f"--scheme: {exc}")
    if base != scheme:
        _fail(f"--scheme {scheme}: the stability analysis does not apply to the "
              f"{PASSIVITY_SUFFIX} schemes (the passivity controller is time-varying, not in "
              f"the linear models); 'hydrohaptic simulate', 'trials' and 'sweep' run it, "
              f"'stability --scheme {base}' bounds the scheme without it")
    p = OneDimParams()
    derived = None
    if machine is not None:
        import hydrohaptic as hh
        from hydrohaptic.analysis.machine_loop import closed_loop_params
        from hydrohaptic.machines import MachineError

        try:
            m = hh.load_machine(machine)
        except MachineError as exc:
            _fail(f"--machine: {exc}")
        try:
            p, derived = closed_loop_params(m, base, env, subject=subject)
        except ValueError as exc:
            field, _, rest = str(exc).partition(": ")
            option = {"env": "--env", "scheme": "--scheme", "subject": "--subject"}.get(field)
            _fail(f"{option}: {rest}" if option else f"--machine {machine}: {exc}")
    elif env != "wall" or subject != "nominal":
        _fail("--env and --subject: they choose the closed loop's parameters; give "
              "--machine too")
    for item in set_ or []:
        try:
            p = parse_assignment(item, p)
        except ValueError as exc:
            _fail(f"--set {item}: {exc}")
    if delay is not None:
        try:
            p = p.with_(delay=delay)
        except ValueError as exc:
            _fail(f"--delay {delay:g}: {exc}")
    from hydrohaptic.cliutil import MAX_DURATION

    if p.delay and not 1e-9 <= p.delay <= MAX_DURATION:
        # the Pade polynomials' coefficients over- or underflow: a bound of 0 or inf (below
        # 1e-20 s), 0 or "Array must not contain infs" (1e15 s and up); 1e12 s: 24 % off
        given = f"--delay {p.delay:g}" if delay is not None else f"--set delay={p.delay:g}"
        _fail(f"{given}: the delay must be 0 or in 1e-9 .. {MAX_DURATION:.0f} s (a day) for "
              "the linear analysis")
    if plot is not None:
        _check_plot(plot)  # before the analysis: a bad path fails at once, writes nothing
    try:
        doc = stability_report(p, scheme)
    except ValueError as exc:  # parameters that each pass but not together (C_s, m_l)
        _fail(f"--set: {exc}")
    doc["gain_unit"] = gain_unit(scheme, doc["gain_name"])
    if derived is not None:
        doc["closed_loop"] = derived
    if plot is not None:
        _plot(p, scheme, doc, plot)
        doc["plot"] = str(plot)
    if as_json:
        sys.stdout.write(json.dumps(doc, indent=2) + "\n")
        return
    mg = doc["max_gain"]
    unit = "" if doc["gain_unit"] == "-" else f" {doc['gain_unit']}"
    typer.echo(f"{scheme}: max {doc['gain_name']} = {'inf' if mg is None else f'{mg:.6g}'}"
               f"{unit}  ({doc['method']}); chosen {doc['gain']:.6g}{unit}, delay "
               f"{p.delay:g} s")
