"""Stability, transparency and passivity analysis of the 1-D teleoperation loops of seed 000.

See :mod:`hydrohaptic.analysis.models` for the models, :mod:`~hydrohaptic.analysis.bounds`
for the gain bounds, :mod:`~hydrohaptic.analysis.transparency`,
:mod:`~hydrohaptic.analysis.passivity` and :mod:`~hydrohaptic.analysis.stiffness`.
"""
