"""Virtual backends: a scripted handle, a simulated operator on a master model, and the
simulated machine (:class:`hydrohaptic.sim.Plant`) as a :class:`MachineDevice`.

Example
-------
>>> h = VirtualHandle()
>>> h.read(0.1).enable, h.read(1.0).enable
(False, True)
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hydrohaptic.devices.base import (
    HandleDevice,
    HandleReading,
    MachineDevice,
    MachineReading,
    register_device,
)
from hydrohaptic.devices.operator_model import OperatorModelHandle


@register_device("virtual")
class VirtualHandle(HandleDevice):
    """Scripted handle: centred with enable released for ``t_enable`` s, then enable held
    and a smooth motion (sines on x and z, fraction of range).

    Parameters
    ----------
    t_enable : float
        When enable is pressed, s.
    t_move : float
        When the motion starts, s (after ``t_enable``).
    amplitude : tuple of 3 float
        Motion amplitude per axis, fraction of range.
    frequency : float
        Hz.
    """

    def __init__(self, t_enable: float = 0.3, t_move: float = 0.5,
                 amplitude: tuple[float, float, float] = (0.6, 0.0, 0.4),
                 frequency: float = 0.25) -> None:
        super().__init__()
        if not (0.0 <= t_enable <= t_move):
            raise ValueError("need 0 <= t_enable <= t_move")
        self.t_enable = t_enable
        self.t_move = t_move
        self.amplitude = amplitude
        self.frequency = frequency

    def read(self, t: float) -> HandleReading:
        """Sample the script at ``t`` (s)."""
        r = HandleReading(enable=t >= self.t_enable)
        if t >= self.t_move:
            w = 2.0 * math.pi * self.frequency
            s, c = math.sin(w * (t - self.t_move)), math.cos(w * (t - self.t_move))
            r.x = [a * s for a in self.amplitude]
            r.xd = [a * w * c for a in self.amplitude]
        return r


class _AwaitingTip:
    """Placeholder operator of :class:`SimOperatorHandle` until the tip is first seen."""

    def __init__(self, hand: Any) -> None:
        self.hand = hand
        self.done = False
        self.rejected = 0


@register_device("sim-operator")
class SimOperatorHandle(OperatorModelHandle):
    """A simulated operator (:class:`~hydrohaptic.operator.ReachOperator`) with a passive
    hand on a 3-DOF maglev master model, reaching ``offset`` (m, cabin frame) from the
    tip's first reported position by sight, in rate mode: an
    :class:`~hydrohaptic.devices.operator_model.OperatorModelHandle` whose operator is
    made when the first feedback frame shows the tip, and who releases enable when done.

    Parameters
    ----------
    offset : tuple of 3 float
        Target relative to the first tip position seen, m.
    subject : str
        Name in :data:`hydrohaptic.operator.SUBJECTS`.
    seed : int
    """

    def __init__(self, offset: tuple[float, float, float] = (0.8, 0.0, -0.4),
                 subject: str = "nominal", seed: int = 0) -> None:
        from hydrohaptic.master import MaglevMaster
        from hydrohaptic.operator import PassiveHand
        from hydrohaptic.operator import subject as make_subject

        super().__init__(_AwaitingTip(PassiveHand()), MaglevMaster(3), sees_tip=True,
                         t_enable=0.3)
        self.subj = make_subject(subject)
        self.offset = offset
        self.seed = seed

    def feedback(self, p_tip: Sequence[float], f_e: Sequence[float]) -> None:
        """Tip position seen by the operator, m; the first one sets the target."""
        if len(p_tip) == 3 and all(math.isfinite(v) for v in p_tip):
            super().feedback(p_tip, f_e)
            if isinstance(self.op, _AwaitingTip):
                from hydrohaptic.operator import ReachOperator

                target = [a + float(b) for a, b in zip(p_tip, self.offset, strict=True)]
                self.op = ReachOperator(self.subj, target, seed=self.seed,
                                        x_max=0.8 * self.master.limits[0].upper,
                                        dt=self.master.dt)

    def read(self, t: float) -> HandleReading:
        """:meth:`OperatorModelHandle.read` (held centred, enable released, until the
        first feedback frame); enable released again once the tip has arrived."""
        r = super().read(t)
        r.enable = r.enable and not self.done
        return r


@register_device("sim")
class SimMachine(MachineDevice):
    """The simulated machine as a machine device; :meth:`step` advances the plant by its
    1 ms step with the last valve command.

    Parameters
    ----------
    machine : str or Machine
        Machine description (name, TOML path or loaded).
    env : str or EnvironmentSpec
        Plant environment.
    seed : int
    q0 : (n,) array, optional
        Initial joint angles, rad (default the plant's working pose).
    """

    def __init__(self, machine: Any = "excavator-20t", env: Any = "block", seed: int = 0,
                 q0: NDArray[np.float64] | None = None) -> None:
        super().__init__()
        import hydrohaptic as hh
        from hydrohaptic.sim import Plant

        self.machine = hh.load_machine(machine) if isinstance(machine, str) else machine
        self.plant = Plant(self.machine, env=env)
        self.seed = seed
        self.q0 = None if q0 is None else np.asarray(q0, dtype=float)
        self.joint_names = tuple(self.machine.joint_names)
        self.valve_names = tuple(self.plant.valve_names)
        self._u = np.zeros(self.plant.n_valves)
        self.meas = self.plant.reset(seed=seed, q=self.q0)

    def open(self) -> None:
        """Reset the plant and compile its kernels (first step is slow)."""
        self.meas = self.plant.reset(seed=self.seed, q=self.q0)
        self.plant.step(np.zeros(self.plant.n_valves))
        self.meas = self.plant.reset(seed=self.seed, q=self.q0)
        self._u[:] = 0.0
        super().open()

    def close(self) -> None:
        """Valves neutral."""
        self._u[:] = 0.0
        super().close()

    def read(self) -> MachineReading:
        """Latest measurement (copies)."""
        m = self.meas
        return MachineReading(m.t, m.q.copy(), m.p_head.copy(), m.p_rod.copy(),
                              m.valve_cmd.copy())

    def write_valves(self, u: NDArray[np.float64]) -> None:
        """Set the command used by the next :meth:`step`; bad values -> neutral."""
        a = np.asarray(u, dtype=float)
        ok = a.ndim == 1 and a.shape[0] == self._u.shape[0]
        if ok:
            for x in a.tolist():  # a plain loop, not all() over a generator
                if not -1.0 <= x <= 1.0:  # NaN fails too
                    ok = False
                    break
        if not ok:
            self.rejected += 1
            self._u.fill(0.0)
            return
        self._u[:] = a

    def step(self) -> None:
        """One plant step (1 ms)."""
        self.meas = self.plant.step(self._u)

    def step_n(self, n: int) -> int:
        """Up to ``n`` plant steps with the last valve command in one call
        (:meth:`Plant.step_n <hydrohaptic.sim.Plant.step_n>`: the same as :meth:`step`
        that many times); returns the steps taken (0: step one at a time, always where
        :meth:`step` is another: a subclass's, e.g. a recorder of the commands, or one
        set on the instance)."""
        if type(self).step is not SimMachine.step or "step" in self.__dict__:
            return 0
        j = self.plant.step_n(self._u, n)
        if j:
            self.meas = self.plant.measurement
        return j
