"""``hydrohaptic machine-station`` and ``hydrohaptic operator-station``.

Both print a JSON summary on stdout when they end (``--duration`` elapsed, SIGINT or
SIGTERM); an invalid configuration exits with code 2 before any socket or bus is opened.
"""

from __future__ import annotations

import json
import signal
import sys
from pathlib import Path
from typing import Annotated, Any

import typer

from hydrohaptic.cliutil import check_duration
from hydrohaptic.runtime.link import parse_address

PlantOpt = Annotated[str, typer.Option("--plant", help="Machine backend: sim or can.")]
MachineOpt = Annotated[str, typer.Option("--machine", help="Machine description name.")]
ListenOpt = Annotated[str, typer.Option("--listen", help="UDP HOST:PORT to listen on.")]
ConnectOpt = Annotated[str, typer.Option("--connect", help="Machine station HOST:PORT.")]
DeviceOpt = Annotated[str, typer.Option(
    "--device", help="Handle: virtual, keyboard, gamepad or sim-operator.")]
SchemeOpt = Annotated[str, typer.Option("--scheme", help="Teleoperation scheme.")]
DurationOpt = Annotated[float | None, typer.Option(
    "--duration", help="Run time, s (at most 86400: a day; default until a signal).")]
LogOpt = Annotated[Path | None, typer.Option("--log", help="MCAP log file.")]
ParamsOpt = Annotated[Path | None, typer.Option(
    "--params", help="PARAMS.toml of 'hydrohaptic identify': feed back the identified "
    "model's endpoint force (IdentifiedForce) instead of the static pressure model.")]


def _fail(message: str) -> None:
    sys.stderr.write(f"error: {message}\n")
    raise typer.Exit(code=2)


def _open_log(path: Path | None, meta: dict[str, Any]) -> Any:
    if path is None:
        return None
    from hydrohaptic.datalog import LogWriter

    try:
        # small chunks: a station killed without warning loses well under a second of log
        return LogWriter(path, meta, chunk_size=32 * 1024)
    except (OSError, ValueError) as exc:
        _fail(str(exc))


def _on_signals(stop: Any) -> None:
    def handler(signum: int, frame: object) -> None:
        stop()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


def machine_station(
    plant: PlantOpt = "sim",
    machine: MachineOpt = "excavator-20t",
    listen: ListenOpt = "127.0.0.1:47800",
    duration: DurationOpt = None,
    log: LogOpt = None,
    params: ParamsOpt = None,
) -> None:
    """Run the machine station: UDP commands -> safety gate -> valves, feedback back.

    With ``--params`` the feedback force is the identified model's estimate (flagged
    estimator); an unreadable file or parameters of another machine exit with code 2
    before any socket or bus is opened."""
    from hydrohaptic.runtime.machine_station import MachineStation, MachineStationConfig

    try:
        addr = parse_address(listen)
        cfg = MachineStationConfig(machine=machine, plant=plant, listen=addr, params=params)
        cfg.validate()  # reads and checks --params against the machine
        if duration is not None:
            check_duration(duration)
    except ValueError as exc:
        _fail(str(exc))
    writer = _open_log(log, {"station": "machine", "machine": machine, "plant": plant,
                             "listen": listen, "params": None if params is None else str(params),
                             "config": repr(cfg)})

    def build() -> Any:
        st = MachineStation(cfg, log=writer)
        st.echo = True
        return st

    _serve(build, writer, duration)


def _serve(build: Any, writer: Any, duration: float | None) -> None:
    """Build and open a station, run it (until ``duration`` s or a signal), close it and
    its log, print its JSON summary. A station that cannot open exits with code 2."""
    try:
        st = build()
        st.open()
    except (OSError, RuntimeError, ValueError) as exc:
        if writer is not None:
            writer.close()
        _fail(str(exc))
    _on_signals(st.stop)
    try:
        st.run(duration)
    finally:
        st.close()
        if writer is not None:
            writer.close()
    sys.stdout.write(json.dumps(st.summary(), indent=2) + "\n")


def operator_station(
    device: DeviceOpt = "virtual",
    connect: ConnectOpt = "127.0.0.1:47800",
    scheme: SchemeOpt = "rate-force",
    duration: DurationOpt = None,
    log: LogOpt = None,
) -> None:
    """Run the operator station: handle -> scheme -> commands; feedback force rendered."""
    from hydrohaptic.devices import available_devices, make_device
    from hydrohaptic.runtime.operator_station import OperatorStation, OperatorStationConfig

    try:
        addr = parse_address(connect)
        cfg = OperatorStationConfig(connect=addr, scheme=scheme)
        cfg.validate()
        if device not in available_devices("handle"):
            raise ValueError(f"--device must be one of {available_devices('handle')}, "
                             f"got {device!r}")
        if duration is not None:
            check_duration(duration)
    except ValueError as exc:
        _fail(str(exc))
    writer = _open_log(log, {"station": "operator", "device": device, "scheme": scheme,
                             "connect": connect})
    _serve(lambda: OperatorStation(cfg, make_device(device), log=writer), writer, duration)
