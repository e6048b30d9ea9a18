"""Inviscid and viscous Burgers fluid by a conservative method of lines (issue 8).

    u_t + (u^2 / 2)_x = nu u_xx    on x in [0, L]      (nu = 0: inviscid, ``Equation`` 1; nu > 0: 2)
    u(0, t) = U(t) = U0 + A sin(-omega t),   U0 > |A| so that the flow always enters at x = 0
    u(x, 0) = U0,   zero-gradient outflow u_x(L, t) = 0

Units: x, L in m; t in s; u (and U0, A) in m/s (the field is the flow speed); nu in m^2/s.

The grid is the linear fluid's (``advection.AdvectionParams``: n nodes x_i = i dx, node 0 the
prescribed inflow, nodes 1..n-1 the states). Node-centred conservative form, i = 1..n-1:

    du_i/dt = -(F_{i+1/2} - F_{i-1/2}) / dx + nu (u_{i+1} - 2 u_i + u_{i-1}) / dx^2

- F_{i-1/2} = G(u_{i-1}, u_i), G the Godunov flux of f(u) = u^2/2 (the exact Riemann flux):
  min of f over [uL, uR] if uL <= uR, max(f(uL), f(uR)) if uL > uR. For u > 0 it is the upwind
  flux f(u_{i-1}).
- Outflow face n-1/2: zero-gradient ghost u_n = u_{n-1}, so F_{n-1/2} = f(u_{n-1}) and no
  viscous flux leaves.
- The viscous term at node 1 uses node 0 (the inflow).

Hence the balance of the fluid's "momentum" P = dx sum(u_i) (nodes 1..n-1), exact on the grid:
dP/dt = G(u_0, u_1) - f(u_{n-1}) - nu (u_1 - u_0) / dx (``BurgersMOL.boundary_fluxes``).

Two-way coupling (``two_way = 1``): the body's force F = h u(q) is taken out of the fluid,
u_t + (u^2/2)_x = nu u_xx - (F / mu) delta(x - q), with the linear fluid's ``advection.Sink``
(the weights that read u(q), divided by dx, the share on node 0 dropped):

    du_i/dt = (the above) + beta (w . nodes) sigma_i,    beta = -h / (mu dx)

and with P = mu dx sum(u_i) the balance becomes (``BurgersMOL.momentum_rates``)

    dP/dt = mu G(u_0, u_1) - mu f(u_{n-1}) - mu nu (u_1 - u_0) / dx - F + w_0 F.

The sink is drag-like (proportional to the u it reads) and slows the flow behind the body. A
strong one (h / mu large against u) can drive the nodes next to it below 0 (each node's share
is fed by the other node's value too), and stop the flow at node 1 when the body sits in the
first cell (then the reversal error below). Its stiffness |h| / (mu dx) enters the step bound.

Time integration (``advance``): scipy's DOP853 driven step by step at rtol 1e-10, atol 1e-12
(measured against 10x tighter tolerances: ~1e-11 after 10 s of doSteps, far below the
coupling errors of 1e-4..1e-8 we measure),
with the step bounded by the linear-stability limit of the current field, recomputed after
every internal step (``BurgersMOL.max_step``):

    1 / dt_max = max|u| / (C dx) + 2 nu / (C dx^2) [+ |h| / (mu dx C) with the two-way sink]

DOP853's stability region holds the upwind circle z = -r (1 - e^{-i theta}) up to r = 3 and
the real interval up to -6.39 (the diffusion symbol reaches -4 nu dt/dx^2 = -2 C); with the
harmonic combination above every mix of the terms stays inside for C <= 3 (checked in the
tests on DOP853's own Butcher tableau). C = 1.5 keeps a factor 2 for the nonlinearity (the
frozen-coefficient analysis is local). So no internal step is CFL-unstable whatever the macro
step H: a long H only takes more internal steps. At rtol 1e-10 the accuracy, not this bound,
sets most steps; the bound matters for large H from a rough field, and for the viscous term at
large n (dt ~ 1.5 dx^2 / (2 nu): n = 200, nu = 0.01 gives ~2e-3 s).

The inflow must stay an inflow: after every internal step the field at node 1 (and U) must be
> 0; otherwise ModelError "flow reverses at the inflow at t = ..." (the time located on the
step's dense output). With U0 > |A| and no sink this cannot happen (the scheme is monotone:
the field stays within [min(U0 - |A|, min u), max(U0 + |A|, max u)]); a strong two-way sink can
do it.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from .advection import AdvectionParams, Equation, PathPiece, Sink, inflow, nodes_with_inflow, path_pieces
from .errors import ModelError

#: Safety factor C of the step bound (DOP853 is linearly stable up to C = 3; see the docstring).
CFL = 1.5
#: DOP853 tolerances inside a step (the internal error must be far below the coupling errors).
RTOL = 1e-10
ATOL = 1e-12

State = np.ndarray
Rates = Callable[[float, State], State]


def flux(u: float | np.ndarray) -> float | np.ndarray:
    """Burgers flux f(u) = u^2 / 2 (m^2/s^2)."""
    return 0.5 * u * u


def godunov_flux(uL: float | np.ndarray, uR: float | np.ndarray) -> float | np.ndarray:
    """The exact Riemann (Godunov) flux of f(u) = u^2/2 between left state uL and right state uR:

        G = min_{u in [uL, uR]} f(u)  if uL <= uR  (rarefaction; f(0) = 0 for a transonic fan)
        G = max(f(uL), f(uR))         if uL > uR   (shock)
    """
    uL, uR = np.asarray(uL, dtype=float), np.asarray(uR, dtype=float)
    nearest_zero = np.minimum(np.maximum(0.0, uL), uR)   # the point of [uL, uR] closest to 0
    return np.where(uL <= uR, flux(nearest_zero), np.maximum(flux(uL), flux(uR)))


def viscosity(params: AdvectionParams) -> float:
    """The nu the equation uses: params.nu for viscous Burgers, 0 for the inviscid one (m^2/s)."""
    return params.nu if params.equation is Equation.VISCOUS_BURGERS else 0.0


class BurgersMOL:
    """The conservative MOL of the module docstring for ``params`` (equation 1 or 2); with a
    ``sink`` (``advection.Sink``, two-way coupling) the body's momentum is taken out at q inside
    ``propagate_path``."""

    def __init__(self, params: AdvectionParams, sink: Sink | None = None) -> None:
        if not params.equation.is_burgers:
            raise ModelError(f"equation = {int(params.equation)} is not a Burgers equation")
        self.params = params
        self.dx = params.dx
        self.nu = viscosity(params)
        self.sink = sink

    def rates(self, nodes: np.ndarray) -> np.ndarray:
        """du/dt of the states (nodes[1:]) given all n nodes (nodes[0] = U(t)), in m/s^2."""
        faces = np.empty(nodes.size)
        faces[:-1] = godunov_flux(nodes[:-1], nodes[1:])   # F_{i-1/2}, i = 1..n-1
        faces[-1] = flux(nodes[-1])                        # outflow: ghost u_n = u_{n-1}
        du = -(faces[1:] - faces[:-1]) / self.dx
        if self.nu:
            jumps = np.diff(nodes)                         # u_i - u_{i-1}, i = 1..n-1
            du += (self.nu / self.dx**2) * (np.append(jumps[1:], 0.0) - jumps)   # u_n - u_{n-1} = 0
        return du

    def boundary_fluxes(self, nodes: np.ndarray) -> dict[str, float]:
        """The terms of dP/dt = inflow - outflow + viscous, P = dx sum(states) (m^2/s^2):
        inflow = G(u_0, u_1), outflow = f(u_{n-1}), viscous = -nu (u_1 - u_0) / dx."""
        return {"inflow": float(godunov_flux(nodes[0], nodes[1])), "outflow": float(flux(nodes[-1])),
                "viscous": -self.nu * (nodes[1] - nodes[0]) / self.dx}

    def momentum_rates(self, nodes: np.ndarray, x: float) -> dict[str, float]:
        """The terms of the two-way fluid's momentum balance, P = mu dx sum(states) (N s):

            dP/dt = inflow - outflow + viscous - force + boundary

        inflow, outflow, viscous = mu times ``boundary_fluxes``; force = F = h u(x) and
        boundary = w_0 F (the sink's share on the prescribed node 0) from ``Sink.momentum_terms``.
        """
        if self.sink is None:
            raise ModelError("momentum_rates needs the two-way sink (two_way = 1)")
        mu = self.params.mu
        return {**{name: mu * value for name, value in self.boundary_fluxes(nodes).items()},
                **self.sink.momentum_terms(nodes, x)}

    def max_step(self, states: np.ndarray, sink_rate: float = 0.0) -> float:
        """Stable internal step (s) for the current field: 1 / dt = max|u| / (C dx) + 2 nu /
        (C dx^2) + sink_rate / C, with max|u| over the states and the inflow's range U0 + |A|
        and sink_rate (1/s) the largest decay rate of an extra linear term (the two-way sink)."""
        p = self.params
        speed = max(float(np.max(np.abs(states))), p.U0 + abs(p.A))
        rate = speed / self.dx + 2.0 * self.nu / self.dx**2 + sink_rate
        return CFL / rate if rate > 0 else math.inf

    def inflow_margin(self, t: float, y: np.ndarray) -> float:
        """min(U(t), u_1): the flow enters at x = 0 while this is > 0 (m/s; y[0] is node 1)."""
        p = self.params
        return min(float(inflow(t, p.A, p.omega, p.U0)), float(y[0]))

    def propagate(self, states: np.ndarray, t: float, H: float) -> np.ndarray:
        """States at t + H from states at t (``advance`` on ``rates``; without a body: the
        two-way sink needs q, so a fluid with a sink steps by ``propagate_path`` only)."""
        if self.sink is not None:
            raise ModelError("the two-way Burgers fluid needs the body's position: use propagate_path")
        p = self.params

        def rhs(s: float, y: np.ndarray) -> np.ndarray:
            return self.rates(nodes_with_inflow(y, s, p))

        return advance(rhs, states, t, H, self.max_step, self.inflow_margin)

    def propagate_path(self, states: np.ndarray, t: float, H: float, q: float, q_der1: float,
                       q_der2: float) -> tuple[np.ndarray, float]:
        """(states at t + H, J = int_0^H u(q(s), t + s) ds) along q(s) = q + q_der1 s + q_der2 s^2/2
        read by ``interpolate`` at clamp(q(s)) (the fluid's impulse is h J).

        J rides along as one more state, J' = (1 - theta) u_i + theta u_{i+1}; the step is cut
        where q(s) crosses a grid node (``path_pieces``), so each piece integrates a smooth
        right-hand side. With the two-way ``sink`` the same weights take beta J' sigma out of
        the states (``advection.Sink``) in the same DOP853 integration, and the step bound
        includes the sink's stiffness |h| / (mu dx).
        """
        p = self.params
        N = p.n - 1
        sink = self.sink
        sink_rate = 0.0 if sink is None else sink.stiffness
        y = np.append(np.asarray(states, dtype=float), 0.0)
        for piece in path_pieces(q, q_der1, q_der2, t, H, p):
            def rhs(s: float, z: np.ndarray, piece: PathPiece = piece) -> np.ndarray:
                nodes = nodes_with_inflow(z[:N], s, p)
                i, w_lo, w_hi = piece.weights_at(s - t)
                felt = w_lo * nodes[i] + w_hi * nodes[i + 1]
                du = self.rates(nodes)
                if sink is not None:   # the body's momentum F = h felt taken out at q(s)
                    du += sink.beta * felt * sink.weights_in_cell(i, w_lo, w_hi)[1]
                return np.append(du, felt)

            y = advance(rhs, y, t + piece.start, piece.end - piece.start,
                        lambda z: self.max_step(z[:N], sink_rate), self.inflow_margin)
        return y[:N], float(y[N])


def reversal(t: float) -> ModelError:
    """The error for a flow that stops entering at x = 0 at time t (s)."""
    return ModelError(f"flow reverses at the inflow at t = {t:.9g} s (u at x = 0 or at the first node "
                      "falls to <= 0): Burgers needs flow into the domain at x = 0")


def advance(rhs: Rates, y0: np.ndarray, t: float, H: float, max_step: Callable[[np.ndarray], float],
            margin: Callable[[float, np.ndarray], float]) -> np.ndarray:
    """y(t + H) of y' = rhs(s, y) by DOP853 (rtol ``RTOL``, atol ``ATOL``), every internal step
    at most max_step(y) of the field at its start; ModelError naming the time if margin(s, y)
    (the inflow: U and u_1) falls to <= 0, or if the solver fails."""
    from scipy import integrate, optimize  # LAZY_SCIPY (see advection)

    y0 = np.asarray(y0, dtype=float)
    if not margin(t, y0) > 0:
        raise reversal(t)
    solver = integrate.DOP853(rhs, t, y0, t + H, rtol=RTOL, atol=ATOL, max_step=max_step(y0))
    while solver.status == "running":
        message = solver.step()
        if solver.status == "failed":
            raise ModelError(f"Burgers step from t = {t!r} failed at t = {solver.t!r}: {message}")
        if not margin(solver.t, solver.y) > 0:
            sol = solver.dense_output()
            raise reversal(optimize.brentq(lambda s: margin(s, sol(s)), solver.t_old, solver.t, xtol=1e-12))
        solver.max_step = max_step(solver.y)
    return solver.y
