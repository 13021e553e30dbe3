"""The DMP maths: phase, basis, forcing term, learning target, ridge fit, coupling terms, integrator.

Notation (Hoffmann et al. 2009; the thesis' eq. 8-9 with the sign of eq. 8), per dimension d:

    tau * dv = K_d (g - x) - D_d v - K_d (g - x0) s + K_d f_d(s) + p(x, v)      (transformation)
    tau * dx = v                                                                (v is tau-scaled)
    tau * ds = -alpha s / (1 + a_e |e|^2)                                       (canonical, e: tracking error)
    f_d(s)   = s * sum_i w_di psi_i(s) / sum_i psi_i(s),   psi_i(s) = exp(-h_i (s - c_i)^2)

x, g, x0 are metres, tau seconds, K and D dimensionless (tau carries the time unit), s in (0, 1].
Because v = tau dx/dt, the state this package integrates is (x, xd = dx/dt): a change of tau then leaves
the velocity continuous by construction. Nothing here does I/O; `Integrator` allocates nothing per step.
"""

from dmpd.dmp.basis import Basis, alpha_for_final_phase, make_basis, phase_spaced_basis, time_spaced_basis
from dmpd.dmp.coupling import obstacle_term, phase_rate_factor
from dmpd.dmp.fit import design_matrix, fit_weights, forcing_target
from dmpd.dmp.forcing import activations, forcing
from dmpd.dmp.integrator import Integrator
from dmpd.dmp.phase import phase, phase_time

__all__ = [
    "Basis",
    "Integrator",
    "activations",
    "alpha_for_final_phase",
    "design_matrix",
    "fit_weights",
    "forcing",
    "forcing_target",
    "make_basis",
    "obstacle_term",
    "phase",
    "phase_rate_factor",
    "phase_spaced_basis",
    "phase_time",
    "time_spaced_basis",
]
