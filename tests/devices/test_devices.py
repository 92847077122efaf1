"""Registry, virtual handles, keyboard, gamepad (pygame, SDL dummy drivers)."""

from __future__ import annotations

import os

import numpy as np
import pytest

from hydrohaptic.devices import DeviceError, available_devices, make_device
from hydrohaptic.devices.gamepad import GamepadHandle
from hydrohaptic.devices.keyboard import KeyboardHandle
from hydrohaptic.devices.virtual import SimMachine


def test_registry():
    assert set(available_devices("handle")) >= {"virtual", "keyboard", "gamepad", "sim-operator"}
    assert set(available_devices("machine")) >= {"sim", "can"}
    with pytest.raises(DeviceError, match="unknown device"):
        make_device("telepathy")


def test_virtual_handle_script():
    h = make_device("virtual")
    r0, r1 = h.read(0.0), h.read(1.5)
    assert not r0.enable and r0.x == [0.0, 0.0, 0.0]
    assert r1.enable and abs(r1.x[0]) > 0.1


def test_sim_machine_rejects_bad_valves():
    m = SimMachine(env="none")
    m.open()
    m.write_valves(np.array([0.0, np.nan, 0.0, 0.0]))
    assert m.rejected == 1 and np.all(m._u == 0.0)
    m.write_valves(np.array([0.0, 1.5, 0.0, 0.0]))
    assert m.rejected == 2 and np.all(m._u == 0.0)
    for bad in (np.array([0.0, 0.0, 0.0]), np.zeros((2, 4)), np.array([-np.inf, 0, 0, 0]),
                np.array([0.0, 0.0, 0.0, -1.0000001])):
        m.write_valves(np.array([0.5, 0.5, 0.5, 0.5]))
        m.write_valves(bad)  # wrong length, 2-D, infinite, just out of range: neutral
        assert np.all(m._u == 0.0)
    assert m.rejected == 6
    m.write_valves(np.array([1.0, -1.0, 0.25, 0.0]))  # the limits themselves pass
    assert m.rejected == 6 and m._u.tolist() == [1.0, -1.0, 0.25, 0.0]
    m.step()
    assert m.plant.rejected_commands == 0
    m.close()


def test_keyboard_keys():
    typed = iter(["w", "w", " ", "", "e", "x", "c", "t", "q"])
    k = KeyboardHandle(keys=lambda: next(typed, ""), step=0.1)
    k.open()
    assert k.read(0.0).x[0] == pytest.approx(0.1)
    assert k.read(0.01).x[0] == pytest.approx(0.2)
    assert k.read(0.02).enable
    r = k.read(1.02)  # no key for 1 s: decays to centre
    assert r.x[0] < 0.2
    r = k.read(1.03)
    assert r.estop and not r.enable
    assert k.read(1.04).reset
    assert k.read(1.05).x == [0.0, 0.0, 0.0]
    r = k.read(1.06)
    assert r.tare and not r.reset
    assert k.read(1.07).quit
    k.close()


class FakeJoystick:
    """pygame.joystick.Joystick's interface, for the mapping logic."""

    def __init__(self) -> None:
        self.axes = [0.0] * 6
        self.buttons = [0] * 12
        self.rumbles: list[tuple[float, float, int]] = []

    def get_numaxes(self) -> int:
        return len(self.axes)

    def get_numbuttons(self) -> int:
        return len(self.buttons)

    def get_axis(self, i: int) -> float:
        return self.axes[i]

    def get_button(self, i: int) -> int:
        return self.buttons[i]

    def rumble(self, lo: float, hi: float, ms: int) -> bool:
        self.rumbles.append((lo, hi, ms))
        return True

    def stop_rumble(self) -> None:
        self.rumbles.append((0.0, 0.0, 0))


def test_gamepad_mapping_deadzone_buttons_rumble():
    j = FakeJoystick()
    g = GamepadHandle(joystick=j)
    g.open()
    j.axes[1] = -1.0  # stick up = forward
    j.axes[0] = 0.05  # inside the deadzone
    j.axes[3] = float("nan")
    j.buttons[4] = 1
    r = g.read(0.0)
    assert r.x[0] == pytest.approx(1.0) and r.x[1] == 0.0 and r.x[2] == 0.0
    assert r.enable and not r.estop and g.rejected == 1
    j.buttons[1] = 1
    assert g.read(0.01).estop and not g.read(0.011).tare
    j.buttons[3] = 1  # Y: force re-tare
    assert g.read(0.012).tare
    g.render([0.0, 0.0, 0.0], [3000.0, 300.0, 300.0])
    assert j.rumbles[-1][0] == pytest.approx(1.0)
    g.close()


def test_gamepad_pygame_dummy_drivers(monkeypatch):
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    monkeypatch.setenv("SDL_AUDIODRIVER", "dummy")
    monkeypatch.setenv("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    import pygame

    pygame.display.init()
    pygame.joystick.init()
    try:
        n = pygame.joystick.get_count()
        if n == 0:
            # pygame exposes no SDL virtual joystick: check the no-pad path, then skip
            with pytest.raises(DeviceError, match="no joystick"):
                GamepadHandle(index=0).open()
            pytest.skip("SDL dummy drivers give no virtual joystick in pygame "
                        f"{pygame.version.ver}; mapping tested with a fake joystick")
        g = GamepadHandle(index=0)
        g.open()
        r = g.read(0.0)
        assert len(r.x) == 3
        g.close()
    finally:
        pygame.joystick.quit()
        pygame.display.quit()


@pytest.mark.hardware
def test_real_gamepad():
    if not os.environ.get("HYDROHAPTIC_GAMEPAD"):
        pytest.skip("set HYDROHAPTIC_GAMEPAD=1 with a pad connected")
    g = GamepadHandle()
    g.open()
    assert len(g.read(0.0).x) == 3
    g.close()


def test_sim_operator_reaches_by_sight_through_the_stations() -> None:
    """The ``sim-operator`` handle (an OperatorModelHandle whose reach target is set from
    the first tip it sees) arms the machine, drives the tip to the target and releases
    enable when it is there (the machine logs ``deadman``)."""
    import math

    from hydrohaptic.devices.virtual import SimOperatorHandle
    from hydrohaptic.runtime.harness import StationPair

    pair = StationPair(handle=SimOperatorHandle(offset=(0.5, 0.0, -0.3)), scheme="rate-none")
    try:
        pair.run(8.0)
        h = pair.handle
        assert pair.kinds()[:3] == ["station_start", "paired", "armed"]
        assert h.done and "deadman" in pair.kinds()
        assert math.dist(pair.machine.p_tip_C.tolist(), h.op.target) < 0.1  # m
    finally:
        pair.close()
