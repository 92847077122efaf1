"""Bad input on the command line as a careless user types it: each case is one line
``error: ...`` on stderr naming the option and the value, exit code 2, no traceback,
nothing on stdout and nothing left behind (no output file or folder of a refused command).

The commands run in this process through :func:`hydrohaptic.cliutil.run_app` (what the
console script runs), in an empty current folder. Every case is refused before anything is
simulated, so the file takes seconds.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from hydrohaptic.cli import app
from hydrohaptic.cliutil import max_workers, run_app


def _refused(capsys: pytest.CaptureFixture[str], folder: Path, *args: str) -> str:
    """Run a refused command line in ``folder``; its one error line (exit 2, nothing on
    stdout, no traceback, no new file in ``folder``)."""
    before = sorted(folder.rglob("*"))
    try:
        rc = run_app(app, list(args))
    except Exception as exc:  # what the console script would print as a traceback
        pytest.fail(f"{args}: traceback {type(exc).__name__}: {exc}")
    cap = capsys.readouterr()
    lines = [ln for ln in cap.err.splitlines() if ln.strip() and not ln.startswith("warning: ")]
    assert rc == 2, (args, rc, cap.out, cap.err)
    assert len(lines) == 1 and lines[0].startswith("error: "), (args, cap.err)
    assert cap.out == "", (args, cap.out)
    assert sorted(folder.rglob("*")) == before, (args, "a refused command left output")
    return lines[0]


SWEEP = ("sweep", "--out", "o", "--duration", "0.1", "--gains", "1", "--delays", "0",
         "--subjects", "expert", "--schemes", "rate-force")


def _refused_naming(capsys: pytest.CaptureFixture[str], folder: Path,
                    monkeypatch: pytest.MonkeyPatch, args: tuple[str, ...],
                    names: list[str]) -> None:
    """Run ``args`` in ``folder`` (which holds a plain file ``afile``) and check the one
    refusal line names every one of ``names``."""
    monkeypatch.chdir(folder)
    (folder / "afile").write_text("not a folder\n")
    line = _refused(capsys, folder, *args)
    for name in names:
        assert name in line, (args, line)


def _sweep(**over: str) -> tuple[str, ...]:
    args = list(SWEEP)
    for name, value in over.items():
        if value == "":
            args += [f"--{name}"]
            continue
        opt = f"--{name}"
        if opt in args:
            args[args.index(opt) + 1] = value
        else:
            args += [opt, value]
    return tuple(args)


TRIALS = ("trials", "--out", "o", "--reps", "1", "--trial-time", "1.5", "--subjects",
          "expert", "--targets", "5000")


EXPERIMENTS = [
    # malformed lists: an empty item was dropped silently, an empty list ran nothing
    (_sweep(gains="1,,2"), ["--gains", "'1,,2'", "item 2 is empty"]),
    (_sweep(delays="0,"), ["--delays", "'0,'"]),
    (_sweep(schemes=","), ["--schemes", "empty"]),
    # the same value twice: the same cells run twice, two rows of one key in sweep.csv
    (_sweep(gains="1,1.0"), ["--gains", "1 is given twice"]),
    (_sweep(subjects="expert,expert"), ["--subjects", "'expert' is given twice"]),
    ((*TRIALS, "--schemes", "rate-stiffness,rate-stiffness"), ["--schemes", "twice"]),
    (_sweep(subjects=","), ["--subjects", "empty"]),
    # a delay far longer than the cell: a MemoryError traceback (a petabyte delay line)
    (_sweep(delays="1e12"), ["delays", "1000000000000.0"]),
    # a cell too short to judge: "zero-size array to reduction operation" traceback
    (_sweep(duration="0.02"), ["duration", "at least 0.1 s", "0.02"]),
    # a scheduler address without a port: Dask's ValueError traceback
    (_sweep(scheduler="bogus"), ["--scheduler", "'bogus'"]),
    # ten thousand local workers: "too many open files", then a hang
    (_sweep(workers="10000"), ["--workers", "10000"]),
    # --workers with --scheduler: ignored before
    (_sweep(workers="2", scheduler="127.0.0.1:1"), ["--workers 2", "--scheduler"]),
    # an output folder that is a file
    (_sweep(out="afile"), ["--out afile", "is a file"]),
    ((*TRIALS, "--targets", "1,,2"), ["--targets", "'1,,2'"]),
    ((*TRIALS, "--subjects", ","), ["--subjects", "empty"]),
    ((*TRIALS, "--schemes", "rate-stiffness,"), ["--schemes", "item 2 is empty"]),
    # refused by run_trials only after out/ and out/logs/ were made
    ((*TRIALS, "--subjects", "bogus"), ["'bogus'"]),
    ((*TRIALS, "--targets", "1e12"), ["targets", "1000000000000.0"]),
    ((*TRIALS, "--delay", "-1"), ["delay", "-1"]),
    # a delay longer than the trial: exit 0 with "0 trials" and a trials.json of NaNs
    ((*TRIALS, "--delay", "1e12"), ["delay", "1000000000000.0"]),
    ((*TRIALS, "--workers", "10000"), ["--workers", "10000"]),
    # a hundred million repetitions: minutes without a line, then hours
    ((*TRIALS, "--reps", "100000000"), ["--reps 100000000", "more than 86400 s"]),
    ((*TRIALS, "--out", "afile"), ["--out afile", "is a file"]),
    # --human: a bad port refused by the server only after out/logs/ was made
    (("trials", "--human", "--out", "o", "--port", "70000"), ["--port", "70000"]),
    (("trials", "--human", "--out", "o", "--targets", "1,,2"), ["--targets", "'1,,2'"]),
]


@pytest.mark.parametrize(("args", "names"), EXPERIMENTS,
                         ids=[" ".join(a[1:]) for a, _ in EXPERIMENTS])
def test_experiments_bad_input(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                               monkeypatch: pytest.MonkeyPatch, args: tuple[str, ...],
                               names: list[str]) -> None:
    _refused_naming(capsys, tmp_path, monkeypatch, args, names)


def test_workers_bound_is_per_core() -> None:
    import os

    assert max_workers() == 4 * (os.cpu_count() or 1)


def test_sweep_unreachable_scheduler_leaves_no_folder(
        capsys: pytest.CaptureFixture[str], tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch) -> None:
    """The --out folder made for a sweep whose scheduler cannot be reached is removed
    again (the connection is refused at once here, not after Dask's 30 s)."""
    import hydrohaptic.experiments.sweep as sweep_mod

    def unreachable(*args: object, **kw: object) -> None:
        raise OSError("Timed out trying to connect to tcp://127.0.0.1:1 after 30 s")

    monkeypatch.setattr(sweep_mod, "run_sweep", unreachable)
    monkeypatch.chdir(tmp_path)
    args = [a for a in SWEEP]
    line = _refused(capsys, tmp_path, *args, "--scheduler", "127.0.0.1:1")
    assert "--scheduler '127.0.0.1:1'" in line and "Timed out" in line
    # a resumed sweep's existing folder is kept
    (tmp_path / "o").mkdir()
    (tmp_path / "o" / "sweep.csv").write_text("key\n")
    _refused(capsys, tmp_path, *args, "--scheduler", "127.0.0.1:1")
    assert (tmp_path / "o" / "sweep.csv").exists()


STABILITY = [
    # a negative gain was taken: "chosen -100 1/s" below the bound reads as stable
    (("stability", "--set", "K_for=-1"), ["--set K_for=-1", "K_for", "-1"]),
    (("stability", "--set", "K_vel=-1"), ["--set K_vel=-1", "K_vel"]),
    (("stability", "--scheme", "rate-stiffness", "--set", "K_max=-5"), ["K_max", "-5"]),
    # --plot: a traceback (x.txt), ".png" written for ".", "fig.png" for "fig", and the
    # missing folder found only after the analysis
    (("stability", "--plot", "x.txt"), ["--plot x.txt", "'.txt'"]),
    (("stability", "--plot", "."), ["--plot .", "is a folder"]),
    (("stability", "--plot", "fig"), ["--plot fig", "no file type"]),
    (("stability", "--plot", "nodir/x.png"), ["--plot nodir/x.png", "does not exist"]),
    (("stability", "--plot", "afile/x.png"), ["--plot afile/x.png", "is a file"]),
]


@pytest.mark.parametrize(("args", "names"), STABILITY,
                         ids=[" ".join(a[1:]) for a, _ in STABILITY])
def test_stability_bad_input(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                             monkeypatch: pytest.MonkeyPatch, args: tuple[str, ...],
                             names: list[str]) -> None:
    _refused_naming(capsys, tmp_path, monkeypatch, args, names)


def test_stability_zero_gain_and_plot_still_work(capsys: pytest.CaptureFixture[str],
                                                 tmp_path: Path) -> None:
    """K_for = 0 (no force feedback) is a gain, not bad input; a .png plot is written."""
    plot = tmp_path / "bound.png"
    assert run_app(app, ["stability", "--set", "K_for=0", "--plot", str(plot)]) == 0
    assert "chosen 0" in capsys.readouterr().out
    assert plot.read_bytes()[:4] == b"\x89PNG"


#: A parameter file of 'hydrohaptic identify --model gravity' (as it writes one).
GRAVITY_PARAMS = """[model]
machine = "excavator-20t"
model = "gravity"
offsets = false
actuators = ["swing", "boom", "stick", "bucket"]
cond = 47.98
n_samples = 52
[params]
"boom.rho_x" = 14455.4
"boom.rho_z" = 2301.3
"stick.rho_x" = 1952.2
"stick.rho_z" = 405.6
"bucket.rho_x" = 680.1
"bucket.rho_z" = 215.5
[std]
"boom.rho_x" = 153.0
"boom.rho_z" = 71.8
"stick.rho_x" = 122.2
"stick.rho_z" = 100.2
"bucket.rho_x" = 48.6
"bucket.rho_z" = 44.4
"""


@pytest.fixture(scope="module")
def short_log(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A 0.2 s simulated log (MCAP) and a gravity parameter file beside it."""
    import hydrohaptic as hh
    from hydrohaptic.sim.run import run_open_loop

    d = tmp_path_factory.mktemp("h9_log")
    log = d / "run.mcap"
    run_open_loop(hh.load_machine("excavator-20t"), env="none", input_name="steps",
                  duration=0.2, seed=0, log_path=log)
    params = d / "run.params.toml"
    params.write_text(GRAVITY_PARAMS)
    return log, params


def test_estimation_bad_output_paths(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                                     monkeypatch: pytest.MonkeyPatch,
                                     short_log: tuple[Path, Path]) -> None:
    log, params = short_log
    monkeypatch.chdir(tmp_path)
    (tmp_path / "sub").mkdir()
    before = log.read_bytes()
    cases = [
        # a folder as --out: "PosixPath('.') has an empty name" traceback
        (("identify", str(log), "--out", "."), ["--out .", "is a folder"]),
        (("estimate", str(log), "--params", str(params), "--out", "."),
         ["--out .", "is a folder"]),
        # an existing folder: found after the estimate was computed
        (("estimate", str(log), "--params", str(params), "--out", "sub"),
         ["--out sub", "is a folder"]),
        # the input as the output: the log was replaced by its own estimate (exit 0)
        (("estimate", str(log), "--params", str(params), "--out", str(log)),
         [f"--out {log}", "is the input file"]),
        (("estimate", str(log), "--params", str(params), "--out", str(params)),
         [f"--out {params}", "is the input file"]),
        (("identify", str(log), "--out", str(log)), [f"--out {log}", "is the input file"]),
        # a hundred million noise draws: no line for hours
        (("identify", str(log), "--noise-draws", "100000000"), ["--noise-draws", "100000000"]),
        # a folder as --params: "no such parameter file"
        (("estimate", str(log), "--params", "sub", "--out", "e.mcap"),
         ["sub", "is a folder"]),
    ]
    for args, names in cases:
        line = _refused(capsys, tmp_path, *args)
        for name in names:
            assert name in line, (args, line)
    assert log.read_bytes() == before
    assert sorted(p.name for p in log.parent.iterdir()) == ["run.mcap", "run.params.toml"]


def test_estimate_of_a_short_log_still_writes(capsys: pytest.CaptureFixture[str],
                                              tmp_path: Path,
                                              short_log: tuple[Path, Path]) -> None:
    log, params = short_log
    out = tmp_path / "e.mcap"
    assert run_app(app, ["estimate", str(log), "--params", str(params), "--out",
                         str(out)]) == 0, capsys.readouterr().err
    assert out.stat().st_size > 0 and "estimates (gravity)" in capsys.readouterr().out


STATIONS = [
    # refused only after the --log file was opened: a log of a station that never ran
    (("machine-station", "--insecure", "--duration", "0.1", "--cpus", "a", "--log", "x.mcap"),
     ["--cpus", "'a'"]),
    (("machine-station", "--insecure", "--duration", "0.1", "--rt-priority", "100", "--log",
      "x.mcap"), ["--rt-priority", "100"]),
    (("operator-station", "--insecure", "--duration", "0.1", "--rt-priority", "-1", "--log",
      "x.mcap"), ["--rt-priority", "-1"]),
    # a CPU that is not there, a negative one, an empty list: one warning, then it ran
    (("machine-station", "--insecure", "--duration", "0.1", "--rt-priority", "0", "--cpus",
      "9999"), ["--cpus 9999", "no CPU 9999"]),
    (("machine-station", "--insecure", "--duration", "0.1", "--rt-priority", "0", "--cpus",
      "-1"), ["--cpus -1", "no CPU -1"]),
    (("operator-station", "--insecure", "--duration", "0.1", "--rt-priority", "0", "--cpus",
      ","), ["--cpus", "empty"]),
    (("machine-station", "--insecure", "--duration", "0.1", "--cpus", "0,,1"),
     ["--cpus", "item 2 is empty"]),
    (("machine-station", "--insecure", "--duration", "0.1", "--cpus", "0,0"),
     ["--cpus", "'0' is given twice"]),
    # the address errors did not name the option
    (("machine-station", "--insecure", "--listen", "bogus"), ["--listen", "'bogus'"]),
    (("operator-station", "--insecure", "--connect", "bogus"), ["--connect", "'bogus'"]),
    (("operator-station", "--insecure", "--connect", "127.0.0.1:0"),
     ["--connect 127.0.0.1:0", "port 0"]),
    (("machine-station", "--insecure", "--log", "."), ["--log .", "is a folder"]),
    # a handle that cannot open: the --log file was left behind (--rt-priority 0 and no
    # --cpus: the test process keeps its scheduling)
    (("operator-station", "--insecure", "--duration", "0.1", "--rt-priority", "0",
      "--device", "evdev:/nonexistent", "--log", "x.mcap"), ["/nonexistent"]),
]


@pytest.mark.parametrize(("args", "names"), STATIONS,
                         ids=[" ".join(a) for a, _ in STATIONS])
def test_stations_bad_input(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                            monkeypatch: pytest.MonkeyPatch, args: tuple[str, ...],
                            names: list[str]) -> None:
    _refused_naming(capsys, tmp_path, monkeypatch, args, names)


def test_station_realtime_line_waits_for_the_open(capsys: pytest.CaptureFixture[str],
                                                  tmp_path: Path,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    """A station that cannot open prints its one error line only (the "realtime: ..." line
    came first before); one that opens prints the realtime line. apply_realtime is
    replaced: the test process keeps its own scheduling and CPUs."""
    import hydrohaptic.devices.realtime as realtime

    asked: list[tuple[int, object]] = []

    def fake(priority: int = 0, cpus: object = None, pid: int = 0) -> tuple[bool, str]:
        asked.append((priority, cpus))
        return True, f"realtime: SCHED_FIFO priority {priority}, CPUs {cpus}"

    monkeypatch.setattr(realtime, "apply_realtime", fake)
    monkeypatch.chdir(tmp_path)
    _refused(capsys, tmp_path, "operator-station", "--insecure", "--duration", "0.1",
             "--cpus", "0", "--device", "evdev:/nonexistent")
    assert asked == [(10, [0])]  # asked for before the station is built, as before
    import signal

    handlers = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        rc = run_app(app, ["machine-station", "--insecure", "--duration", "0.05", "--cpus",
                           "0", "--listen", "127.0.0.1:0"])
    finally:
        for sig, handler in handlers.items():  # the station's own, for its run
            signal.signal(sig, handler)
    err = capsys.readouterr().err
    assert rc == 0 and "realtime: SCHED_FIFO priority 10, CPUs [0]" in err, err


@pytest.mark.parametrize(("args", "names"), [
    # ten thousand workers: as many spawned processes (never run here on the old code)
    (("demo", "--quick", "--workers", "10000", "--out", "o"), ["--workers", "10000"]),
    # "[Errno 17] File exists: 'afile'": no option named
    (("demo", "--quick", "--out", "afile"), ["--out afile", "is a file"]),
    (("demo", "--quick", "--out", "afile/o"), ["--out afile/o", "is a file"]),
])
def test_demo_bad_input(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                        monkeypatch: pytest.MonkeyPatch, args: tuple[str, ...],
                        names: list[str]) -> None:
    _refused_naming(capsys, tmp_path, monkeypatch, args, names)


def test_view_refusals_leave_no_log(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                                    monkeypatch: pytest.MonkeyPatch) -> None:
    """A --rate or --port the server refuses, or a port in use, came after the session had
    opened its --log file: an empty log of a session that never ran was left."""
    import socket

    monkeypatch.chdir(tmp_path)
    base = ("view", "--duration", "0.1", "--log", "x.mcap")
    assert "rate" in _refused(capsys, tmp_path, *base, "--port", "0", "--rate", "0")
    assert "70000" in _refused(capsys, tmp_path, *base, "--port", "70000")
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen(1)
        port = busy.getsockname()[1]
        _refused(capsys, tmp_path, *base, "--port", str(port))
    assert "--log ." in _refused(capsys, tmp_path, "view", "--duration", "0.1", "--log", ".")
    # a log that was there before a refused start is not removed
    (tmp_path / "x.mcap").write_bytes(b"old")
    _refused(capsys, tmp_path, *base, "--port", "0", "--scheme", "bogus")
    assert (tmp_path / "x.mcap").read_bytes() == b"old"


def test_simulate_closed_loop_negative_seed(capsys: pytest.CaptureFixture[str],
                                            tmp_path: Path,
                                            monkeypatch: pytest.MonkeyPatch) -> None:
    """numpy's "expected non-negative integer" named neither --seed nor the value."""
    monkeypatch.chdir(tmp_path)
    line = _refused(capsys, tmp_path, "simulate", "excavator-20t", "--duration", "0.05",
                    "--scheme", "rate-force", "--seed", "-5", "--log", "x.mcap")
    assert "seed" in line and "-5" in line, line


def test_trials_progress_counts_trials(tmp_path: Path) -> None:
    """One subject's trials showed no progress until all were done (the count was of
    subjects: 0 of 1, then 1 of 1); now each trial counts."""
    from hydrohaptic.experiments.trials import run_trials

    seen: list[tuple[int, int]] = []
    rows = run_trials("log-loader-215", "rate-stiffness", ["expert"], [5000.0, 10000.0], 1,
                      trial_time=1.5, workers=1, progress=lambda d, t: seen.append((d, t)))
    assert len(rows) == 2 and seen == [(1, 2), (2, 2)]


@pytest.mark.parametrize(("args", "option", "value"), [
    (("sweep", "--workers", "abc"), "--workers", "'abc'"),
    (("trials", "--reps", "1.5"), "--reps", "'1.5'"),
    (("view", "--port=x"), "--port", "'x'"),
    (("simulate", "excavator-20t", "--duration", ""), "--duration", "''"),
])
def test_parser_refusals_name_the_value(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                                        monkeypatch: pytest.MonkeyPatch,
                                        args: tuple[str, ...], option: str,
                                        value: str) -> None:
    """typer's "Invalid value for '--workers': Input should be a valid integer" named the
    option but not what was given."""
    monkeypatch.chdir(tmp_path)
    line = _refused(capsys, tmp_path, *args)
    assert f"got {value}" in line and f"'{option}'" in line, line


def test_unwritable_output_folders_are_named(capsys: pytest.CaptureFixture[str],
                                             tmp_path: Path,
                                             monkeypatch: pytest.MonkeyPatch) -> None:
    """A folder the user cannot write to: refused before any work, naming the option (the
    tests may run as root, who may write anywhere: os.access answers "no" for ro/ here)."""
    import os

    ro = tmp_path / "ro"
    ro.mkdir()
    real_access = os.access

    def access(path: object, mode: int, **kw: object) -> bool:
        if Path(str(path)).resolve() == ro.resolve() and mode & os.W_OK:
            return False
        return real_access(path, mode, **kw)  # type: ignore[arg-type]

    monkeypatch.setattr(os, "access", access)
    monkeypatch.chdir(tmp_path)
    for args, option in [(("stability", "--plot", "ro/x.png"), "--plot ro/x.png"),
                         (("demo", "--quick", "--out", "ro/d"), "--out ro/d"),
                         (("demo", "--quick", "--out", "ro"), "--out ro"),
                         (("view", "--duration", "0.1", "--log", "ro/x.mcap"),
                          "--log ro/x.mcap")]:
        line = _refused(capsys, tmp_path, *args)
        assert option in line and "not writable" in line, line


CONFLICTS = [
    # options of another mode, ignored before
    (("trials", "--subject", "P01", "--reps", "1"), ["--subject", "--human"]),
    (("trials", "--rest", "5", "--device", "gamepad"), ["--rest, --device", "--human"]),
    (("trials", "--open"), ["--open", "--human"]),
    (("demo", "--live", "--quick"), ["--quick", "--live"]),
    (("demo", "--live", "--out", "x", "--workers", "3"), ["--out, --workers", "--live"]),
    (("machine-station", "--insecure", "--duration", "0.1", "--log-format", "ros2"),
     ["--log-format ros2", "--log"]),
    (("operator-station", "--insecure", "--duration", "0.1", "--log-format", "ros2"),
     ["--log-format ros2", "--log"]),
    (("view", "--duration", "0.1", "--log-format", "ros2"), ["--log-format ros2", "--log"]),
]


@pytest.mark.parametrize(("args", "names"), CONFLICTS, ids=[" ".join(a) for a, _ in CONFLICTS])
def test_conflicting_options(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                             monkeypatch: pytest.MonkeyPatch, args: tuple[str, ...],
                             names: list[str]) -> None:
    _refused_naming(capsys, tmp_path, monkeypatch, args, names)


@pytest.mark.parametrize(("data", "names"), [
    (b"garbage,x\n1,2\n", ["no column key"]),  # KeyError 'gain' traceback before
    (b"\xff\xfe", ["utf-8"]),  # UnicodeDecodeError traceback
])
def test_sweep_resumes_only_a_results_csv(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                                          monkeypatch: pytest.MonkeyPatch, data: bytes,
                                          names: list[str]) -> None:
    """An --out folder holding a sweep.csv that is not one of the sweep's (the file kept)."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "o").mkdir()
    (tmp_path / "o" / "sweep.csv").write_bytes(data)
    line = _refused(capsys, tmp_path, *SWEEP)
    assert "--out o" in line and "sweep.csv" in line and all(n in line for n in names), line
    assert (tmp_path / "o" / "sweep.csv").read_bytes() == data


def test_read_results_names_line_and_column(tmp_path: Path) -> None:
    from hydrohaptic.experiments.sweep import COLUMNS, read_results

    p = tmp_path / "sweep.csv"
    row = ["k", "rate-force", "1", "0", "expert", "1", "True", "0", "x", "0", "0", "0"]
    p.write_text(",".join(COLUMNS) + "\n" + ",".join(row) + "\n")
    with pytest.raises(ValueError, match=r"line 2, column f_final_N: 'x' is not a number"):
        read_results(p)
    row[8] = "12.5"
    p.write_text(",".join(COLUMNS) + "\n" + ",".join(row) + "\n")
    assert read_results(p)[0]["f_final_N"] == 12.5


def test_human_alongside_rows_are_checked_before_the_session(
        capsys: pytest.CaptureFixture[str], tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch) -> None:
    """A trials.json whose rows are not trials was taken; the page was served, and after the
    person's session the statistics failed (KeyError 'subject'): their results unwritten."""
    import json

    monkeypatch.chdir(tmp_path)
    doc = {"machine": "log-loader-215", "schemes": {"rate-stiffness": {"trials": [{"x": 1}]}}}
    (tmp_path / "a.json").write_text(json.dumps(doc))
    line = _refused(capsys, tmp_path, "trials", "--human", "--out", "o", "--alongside",
                    "a.json")
    assert "a.json: schemes.rate-stiffness.trials[0]: no field 'machine'" in line, line
    row = {"machine": "log-loader-215", "scheme": "rate-stiffness", "subject": "expert",
           "rep": 0, "order": 0, "target_N": 5000.0, "achieved_N": "5000", "estimated_N": 0.0,
           "error_N": 0.0, "t_stop_s": 1.0, "stopped": True, "oscillation_growth": 0.0,
           "events": 0}
    doc["schemes"]["rate-stiffness"]["trials"] = [row]
    (tmp_path / "a.json").write_text(json.dumps(doc))
    line = _refused(capsys, tmp_path, "trials", "--human", "--out", "o", "--alongside",
                    "a.json")
    assert "trials[0].achieved_N: '5000'" in line, line


@pytest.mark.skipif(not Path("/dev/zero").exists(), reason="needs /dev/zero")
@pytest.mark.parametrize(("args", "names"), [
    # each read the device without end (memory growing) before
    (("machine-station", "--key", "/dev/zero", "--duration", "0.1"),
     ["--key /dev/zero", "not a regular file"]),
    (("machine-station", "--insecure", "--plant", "j1939:/dev/zero", "--duration", "0.1"),
     ["/dev/zero", "too large"]),
    (("operator-station", "--insecure", "--device", "j1939:/dev/zero", "--duration", "0.1"),
     ["/dev/zero", "too large"]),
    (("trials", "--human", "--out", "o", "--alongside", "/dev/zero"),
     ["/dev/zero", "more than"]),
])
def test_endless_input_files_are_refused(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                                         monkeypatch: pytest.MonkeyPatch,
                                         args: tuple[str, ...], names: list[str]) -> None:
    _refused_naming(capsys, tmp_path, monkeypatch, args, names)


def test_trials_line_counts_the_trials_run(capsys: pytest.CaptureFixture[str],
                                           tmp_path: Path) -> None:
    """One trial run printed "0 trials, mean error nan N" (the statistics' n, which needs
    two trials)."""
    rc = run_app(app, ["trials", "--out", str(tmp_path / "o"), "--subjects", "expert",
                       "--targets", "5000", "--reps", "1", "--trial-time", "1.5"])
    out = capsys.readouterr().out
    assert rc == 0 and "1 trial(s), too few with an achieved force" in out, out
    assert "nan" not in out


@pytest.mark.parametrize(("out", "names"), [
    ("", ["--out .", "is a folder"]),  # "error: . exists; a key is never overwritten"
    (".", ["--out .", "is a folder"]),
    ("nodir/k", ["--out nodir/k", "does not exist"]),  # "nodir/k: No such file or directory"
])
def test_keygen_bad_out(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                        monkeypatch: pytest.MonkeyPatch, out: str, names: list[str]) -> None:
    monkeypatch.chdir(tmp_path)
    line = _refused(capsys, tmp_path, "keygen", "--out", out, "--force")
    for name in names:
        assert name in line, line


def test_station_foxglove_port_in_use_leaves_no_log(capsys: pytest.CaptureFixture[str],
                                                    tmp_path: Path,
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    """--foxglove on a port in use: refused after the --log file was opened, which was
    left behind."""
    pytest.importorskip("foxglove")
    from hydrohaptic.datalog.live import FoxgloveLive

    monkeypatch.chdir(tmp_path)
    busy = FoxgloveLive(0)
    try:
        line = _refused(capsys, tmp_path, "machine-station", "--insecure", "--duration",
                        "0.1", "--log", "x.mcap", "--foxglove", str(busy.port))
    finally:
        busy.close()
    assert str(busy.port) in line, line


@pytest.mark.parametrize(("args", "names"), [
    # a bound of 0 (1e-300 s, 1e15 s), inf (1e-40 s), 24 % off (1e12 s), and a
    # "--set: Array must not contain infs or NaNs" that named neither option nor value
    (("stability", "--set", "delay=1e-300"), ["--set delay=1e-300", "1e-9"]),
    (("stability", "--delay", "1e-40"), ["--delay 1e-40"]),
    (("stability", "--delay", "1e12"), ["--delay 1e+12", "86400"]),
    (("stability", "--delay", "1e100"), ["--delay 1e+100"]),
])
def test_stability_delay_outside_the_analysis(capsys: pytest.CaptureFixture[str],
                                              tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                              args: tuple[str, ...], names: list[str]) -> None:
    _refused_naming(capsys, tmp_path, monkeypatch, args, names)


def test_stability_delay_bounds_still_hold(capsys: pytest.CaptureFixture[str]) -> None:
    """At the ends of the range the bound is sound: at 1e-9 s the zero-delay one (Routh's
    closed form, 0.179485 1/s), at 86400 s on the 1/T law the bound follows from 1e3 to
    1e9 s (7.854e-3 / T: an integrating loop with a delay crosses -180 deg at pi / 2T)."""
    import json

    for delay, expect in (("1e-9", 0.179485), ("86400", 0.00785398 / 86400)):
        assert run_app(app, ["stability", "--delay", delay, "--json"]) == 0
        got = json.loads(capsys.readouterr().out)["max_gain"]
        assert abs(got / expect - 1.0) < 2e-3, (delay, got)
