"""Modal AO controllers with one frame-by-frame interface.

Sign convention (every controller): the measurement ``m_k`` is the residual
wavefront seen by the WFS over frame k (disturbance minus correction, m rms per
mode); the returned command ``c_k`` is the correction the DM/M1 should *hold*
(m rms per mode), so that the residual is ``disturbance - command``.  A positive
gain therefore closes a negative-feedback loop.

``observe(m)`` takes the (n_modes,) measurement of the frame that just ended and
returns the (n_modes,) command to apply after the loop latency; ``reset()`` clears
the internal history; ``state`` is a dict of numpy arrays for inspection.  The ROS
loop nodes drive these objects frame by frame, and
:mod:`wavedriver_control.model.loop_sim` drives them in a vectorised time-domain loop.

The interface is :class:`~.base.Controller`; ``make_controller(kind, n_modes, **params)`` builds one: ``"integrator"``
(:class:`~.integrator.LeakyIntegrator`), ``"lqg"`` (:class:`~.lqg.LQGController`,
needs an identified AR(2) model) and ``"nn"`` (:class:`~.nn.NNController`, needs
PyTorch, imported only here on demand).
"""
from __future__ import annotations

from wavedriver_control.controllers.base import Controller, per_mode
from wavedriver_sim.errors import InputError

__all__ = ["KINDS", "Controller", "make_controller", "per_mode"]

KINDS = ("integrator", "lqg", "nn")


def make_controller(kind: str, n_modes: int, **params) -> Controller:
    """Build a controller of ``kind`` in KINDS for ``n_modes`` modes with its keyword parameters."""
    if kind == "integrator":
        from wavedriver_control.controllers.integrator import LeakyIntegrator

        return LeakyIntegrator(n_modes, **params)
    if kind == "lqg":
        from wavedriver_control.controllers.lqg import LQGController

        return LQGController(n_modes, **params)
    if kind == "nn":
        try:
            from wavedriver_control.controllers.nn import NNController
        except ModuleNotFoundError as exc:  # torch is an optional extra
            raise InputError(f"controller kind 'nn' needs PyTorch (optional extra): {exc}") from exc
        return NNController(n_modes, **params)
    raise InputError(f"controller kind must be one of {KINDS}, got {kind!r}")
