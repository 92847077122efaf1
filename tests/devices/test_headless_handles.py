"""The gamepad and keyboard handles on a host with no display and no terminal (H9's
leftover, docs/reliability.md): one line naming the device and what is missing, exit
code 2 from the operator station, no traceback, no log left behind."""

from __future__ import annotations

import io
import os
import subprocess
import sys
from pathlib import Path

import pytest

from hydrohaptic.devices import DeviceError
from hydrohaptic.devices.keyboard import KeyboardHandle

HEADLESS = {k: v for k, v in os.environ.items()
            if k not in ("DISPLAY", "WAYLAND_DISPLAY", "SDL_VIDEODRIVER", "XDG_RUNTIME_DIR")}


_PAD_PROBE = ("import os\n"
              "from hydrohaptic.devices import DeviceError\n"
              "from hydrohaptic.devices.gamepad import GamepadHandle\n"
              "try:\n"
              "    GamepadHandle().open()\n"
              "    print('OPENED')\n"
              "except DeviceError as e:\n"
              "    print('REFUSED', e)\n"
              "print('driver', os.environ.get('SDL_VIDEODRIVER'))\n")


def _probe_pad() -> subprocess.CompletedProcess[str]:
    """GamepadHandle().open() in a headless process of its own (SDL's state and the
    environment are per process)."""
    return subprocess.run([sys.executable, "-c", _PAD_PROBE], env=HEADLESS,
                          capture_output=True, text=True, timeout=60,
                          stdin=subprocess.DEVNULL)


@pytest.fixture(scope="module")
def no_pad() -> subprocess.CompletedProcess[str]:
    """The probe's run; skip where a pad is connected (the refusals below need none)."""
    r = _probe_pad()
    if "OPENED" in r.stdout:
        pytest.skip("a pad is connected here")
    return r


class _ClosedStdin(io.StringIO):
    def isatty(self) -> bool:
        raise ValueError("I/O operation on closed file")


@pytest.mark.parametrize("stdin", [io.StringIO(""), _ClosedStdin(), None],
                         ids=["pipe", "closed", "none"])
def test_keyboard_refuses_without_a_terminal(monkeypatch, stdin):
    monkeypatch.setattr(sys, "stdin", stdin)
    k = KeyboardHandle()
    with pytest.raises(DeviceError, match=r"^keyboard: stdin is not a terminal") as e:
        k.open()
    assert "\n" not in str(e.value)
    assert not k.is_open


def test_keyboard_with_its_own_keys_needs_no_terminal(monkeypatch):
    monkeypatch.setattr(sys, "stdin", io.StringIO(""))
    k = KeyboardHandle(keys=lambda: "w")
    k.open()
    assert k.read(0.0).x[0] == pytest.approx(0.1)
    k.close()


def test_gamepad_without_a_display_or_pad_says_so_in_one_line(no_pad):
    """No display, no SDL_VIDEODRIVER: SDL's Wayland probe used to add its own
    'error: XDG_RUNTIME_DIR is invalid' line on stderr."""
    r = no_pad
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0].startswith("REFUSED gamepad: no joystick 0: SDL sees 0 ("), lines
    if sys.platform.startswith("linux"):
        assert lines[1] == "driver dummy"
    assert r.stderr == ""  # nothing of SDL's own


@pytest.mark.parametrize("device", ["gamepad", "keyboard"])
def test_operator_station_refuses_headless_device(tmp_path: Path, device: str, request):
    if device == "gamepad":
        request.getfixturevalue("no_pad")
    exe = Path(sys.executable).with_name("hydrohaptic")
    key = tmp_path / "station.key"
    subprocess.run([str(exe), "keygen", "--out", str(key)], check=True, capture_output=True,
                   timeout=60)
    log = tmp_path / "op.mcap"
    r = subprocess.run([str(exe), "operator-station", "--key", str(key), "--device", device,
                        "--duration", "1", "--log", str(log), "--connect", "127.0.0.1:47871",
                        "--rt-priority", "0"],
                       env=HEADLESS, stdin=subprocess.DEVNULL, capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2, r.stderr
    assert r.stdout == ""
    want = {"gamepad": "error: gamepad: no joystick 0: SDL sees 0 (",
            "keyboard": "error: keyboard: stdin is not a terminal"}[device]
    lines = r.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith(want), r.stderr
    assert not log.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["station.key"]


@pytest.mark.parametrize("device", ["gamepad"])
def test_human_trials_refuse_a_device_that_cannot_open(tmp_path: Path, device: str,
                                                       request):
    """``trials --human --device``: the session opens the handle before the page is
    served; a DeviceError there was a traceback (exit 1). (The keyboard's refusal takes
    the same path.)"""
    if device == "gamepad":
        request.getfixturevalue("no_pad")
    exe = Path(sys.executable).with_name("hydrohaptic")
    out = tmp_path / "trials"
    r = subprocess.run([str(exe), "trials", "--human", "--device", device, "--port", "0",
                        "--out", str(out)],
                       env=HEADLESS, stdin=subprocess.DEVNULL, capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2, r.stderr[-2000:]
    lines = r.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: {device}: "), r.stderr[-2000:]
    assert "Traceback" not in r.stderr and r.stdout == ""
    assert not out.exists()


def test_human_trials_refuse_the_device_before_loading_the_trials(tmp_path: Path, no_pad):
    """The refusal comes before the trials' statistics (scipy.stats), the plant (MuJoCo)
    and the page are loaded: it was about 6 s of imports and set-up on an idle machine."""
    code = ("import sys\n"
            "from hydrohaptic.cli import main\n"
            f"sys.argv = ['hydrohaptic', 'trials', '--human', '--device', 'gamepad', "
            f"'--port', '0', '--out', {str(tmp_path / 'trials')!r}]\n"
            "try:\n"
            "    main()\n"
            "except SystemExit as exc:\n"
            "    print('exit', exc.code)\n"
            "print(sorted(m for m in ('scipy.stats', 'mujoco', 'hydrohaptic.view.trials')\n"
            "             if m in sys.modules))\n")
    r = subprocess.run([sys.executable, "-c", code], env=HEADLESS, stdin=subprocess.DEVNULL,
                       capture_output=True, text=True, timeout=60)
    assert r.stdout.splitlines() == ["exit 2", "[]"], (r.stdout, r.stderr[-2000:])
    assert r.stderr.startswith("error: gamepad: ")
