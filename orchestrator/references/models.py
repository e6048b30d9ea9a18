"""The four monolithic reference models of design.md section 1: one ODE system each, one process.

Every model is the body

    (m + m_a) q'' = -k (q - q_rest) - b q' + h u_q - gamma q' |q'|        (body.acceleration)

driven by a field value u_q read at the body's position. The models differ only in the field:

==================  ===============================================================  ==========
model               u_q(t)                                                           states
==================  ===============================================================  ==========
``pde-ode``         interpolate(nodes_with_inflow(u(t), t), dx, clamp(q)), with the    n + 1
                    MOL fluid du_i/dt = -v (u_i - u_{i-1}) / dx integrated alongside
                    (paper eq. 9; with ``equation`` 1 or 2 the Burgers MOL of
                    ``burgers.BurgersMOL.rates`` instead; with ``two_way = 1`` the
                    sink ``advection.Sink`` added, for every equation)
``characteristics`` exact_field(clamp(q), t, v, A, omega) = U(t - clamp(q)/v)            2
``travelling-wave`` travelling_wave(q, t) = A sin(kappa q - omega t) (paper eq. 10)      2
``underwater``      as ``travelling-wave``, with added mass m_a = 1 kg and quadratic     2
                    drag gamma = 0.2 kg/m by default (paper eq. 11)
==================  ===============================================================  ==========

``clamp(q)`` is ``advection.clamp_position``: outside [0, L] the field is read at the nearest end
(``outside = 0``), or the solve stops with ``ModelError`` when q leaves [0, L] (``outside = 1``).
The wave models have no domain: the wave is defined for every q.

All equations come from ``fmus.physics`` (the same functions the FMUs run); this module only
assembles them into one right-hand side and integrates it with scipy's solve_ivp solvers
(DOP853 by default) at tight tolerance (rtol 1e-10, atol 1e-12 by default), keeping the dense
output so any time grid can be sampled. Units: t in s, q in m, qdot in m/s, u in the unit of
the field (see the physics).

Initial state at ``start``: q = q0 (m), q' = qdot0 (m/s), the field u(x, start) = U0 (default 0).

Burgers (``pde-ode`` with ``equation`` 1 or 2): the same machinery; a shock is a front a few
cells wide in the semi-discrete system, which stays smooth, so DOP853's step control resolves
it (at more cost). A flow that reverses at the inflow (u_1 <= 0) stops the solve with
``burgers.reversal``'s ModelError naming the time (located on the dense output); with
U0 > |A| and no sink it cannot happen.

Kinks. The field felt is only Lipschitz in q: linear interpolation bends at every grid node
and the clamp at each end of [0, L]. Integrated straight through, these kinks cost DOP853 at
rtol 1e-10 an error of ~4e-8 in q on [0, 50] s (and twice the work), far above its tolerance.
So the solver is driven step by step, as solve_ivp does, but each kink in q is an event: at a
crossing (located by root finding on the dense output) the integration stops and restarts in
the next cell from the crossing state. Within a cell the right-hand side is smooth; a trial
stage that strays past the cell's end reads the cell's straight line continued (inside the
cell it is exactly ``interpolate``). This gives ~1e-13 in q at rtol 1e-10. The exact field's
front (x = v (t - start)) and the q'|q'| drag term are left to the step control (measured
~2e-10 and ~1.4e-10).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np
from scipy import integrate, optimize

from fmus.physics import advection, body, burgers, wave
from fmus.physics import fluid as fluid_models
from fmus.physics.errors import ModelError, require_finite
from orchestrator.errors import ConfigurationError
from orchestrator.references.names import ReferenceModel, as_model

__all__ = [
    "METHODS",
    "ReferenceModel",
    "ReferenceSolution",
    "UnknownParameter",
    "as_model",
    "parameters",
    "solve",
]

Number = float | int


class UnknownParameter(ConfigurationError, ValueError):
    """A parameter name the model does not have; the message names it and lists the valid ones.

    A ``ValueError`` and the orchestrator's ``ConfigurationError`` (the command line prints it).
    """

    def __init__(self, model: ReferenceModel, name: str, valid: tuple[str, ...]) -> None:
        self.model = model
        self.name = name
        self.valid = valid
        super().__init__(f"model {model.value!r} has no parameter {name!r} "
                         f"(valid: {', '.join(valid)})")


# --- parameter tables (names as in the FMUs' parameter tables) -----------------------------------

_FLUID_NAMES = ("equation", "v", "L", "n", "A", "omega", "U0", "nu", "scheme", "outside", "two_way",
                "mu")   # + the body's h
_EXACT_FIELD_NAMES = ("v", "L", "A", "omega", "U0", "outside")   # linear advection's exact field: no grid
_WAVE_NAMES = ("A", "omega", "kappa")
_BODY_NAMES = ("m", "k", "b", "h", "q_rest", "m_a", "gamma")
_INITIAL = {"q0": 0.5, "qdot0": 0.0}                     # m, m/s (as the body FMU)
_UNDERWATER = {"m_a": 1.0, "gamma": 0.2}                 # kg, kg/m (paper eq. 11)


def _plain(value: object) -> Number:
    """A dataclass default as a plain number (IntEnum members become their int)."""
    return int(value) if isinstance(value, int) else float(value)


def _defaults_of(instance: object, names: tuple[str, ...]) -> dict[str, Number]:
    return {name: _plain(getattr(instance, name)) for name in names}


def _table(*parts: Mapping[str, Number]) -> Mapping[str, Number]:
    merged: dict[str, Number] = {}
    for part in parts:
        merged.update(part)
    return MappingProxyType(merged)


_FLUID = _defaults_of(advection.AdvectionParams(), _FLUID_NAMES)
_EXACT_FIELD = _defaults_of(advection.AdvectionParams(), _EXACT_FIELD_NAMES)
_WAVE = _defaults_of(wave.WaveParams(), _WAVE_NAMES)
_BODY = _defaults_of(body.BodyParams(), _BODY_NAMES)

_DEFAULTS: dict[ReferenceModel, Mapping[str, Number]] = {
    ReferenceModel.PDE_ODE: _table(_FLUID, _BODY, _INITIAL),
    ReferenceModel.CHARACTERISTICS: _table(_EXACT_FIELD, _BODY, _INITIAL),
    ReferenceModel.TRAVELLING_WAVE: _table(_WAVE, _BODY, _INITIAL),
    ReferenceModel.UNDERWATER: _table(_WAVE, _BODY, _UNDERWATER, _INITIAL),
}


#: The names of each model's parameters by the co-simulation component that has them, so that
#: ``--set`` takes the same ``component.variable`` form as for a system (``fluid.n``, ``body.m``).
_COMPONENTS: dict[ReferenceModel, dict[str, tuple[str, ...]]] = {
    ReferenceModel.PDE_ODE: {"fluid": (*_FLUID_NAMES, "h"), "body": (*_BODY_NAMES, *_INITIAL)},
    ReferenceModel.CHARACTERISTICS: {"fluid": (*_EXACT_FIELD_NAMES, "h"), "body": (*_BODY_NAMES, *_INITIAL)},
    ReferenceModel.TRAVELLING_WAVE: {"wave": _WAVE_NAMES, "body": (*_BODY_NAMES, *_INITIAL)},
    ReferenceModel.UNDERWATER: {"wave": _WAVE_NAMES, "body": (*_BODY_NAMES, *_INITIAL)},
}


def parameter_name(model: ReferenceModel | str, text: str, option: str = "--set") -> str:
    """The model's parameter named ``component.variable`` as in a system (``fluid.n`` -> ``n``)
    or by its plain name (returned as it is; ``solve`` checks it). ConfigurationError naming
    ``option`` for a component the model does not have, or a variable it lacks."""
    component, dot, name = text.partition(".")
    if not dot:
        return text
    model = as_model(model)
    components = _COMPONENTS[model]
    if component not in components:
        raise ConfigurationError(f"{option} {text}: model {model.value!r} has no component {component!r} "
                                 f"(components: {', '.join(components)})")
    if name not in components[component] or name not in _DEFAULTS[model]:
        valid = [n for n in components[component] if n in _DEFAULTS[model]]
        raise ConfigurationError(f"{option} {text}: {component} of model {model.value!r} has no parameter "
                                 f"{name!r} (valid: {', '.join(valid)})")
    return name


def parameters(model: ReferenceModel | str) -> dict[str, Number]:
    """Default parameter values of ``model``, by name (a fresh dict; edit freely).

    Fluid (``pde-ode``; ``characteristics`` has no ``equation``, ``n``, ``nu``, ``scheme``,
    ``two_way``, ``mu``): equation = 0 (linear advection; 1, 2 = inviscid, viscous Burgers),
    v = 0.5 m/s, L = 1 m, n = 20 grid points, A = 0.5, omega = 1 rad/s, U0 = 0 (base flow),
    nu = 0.01 m^2/s (viscous Burgers only), scheme = 1 (upwind),
    outside = 0 (clamp), two_way = 0 (off), mu = 1 (with two_way = 1 the fluid's F = h u_q
    uses the body's ``h``: one parameter for both).
    Wave (``travelling-wave``, ``underwater``): A = 0.5, omega = 1 rad/s, kappa = 1 rad/m.
    Body (all): m = 1 kg, k = 1 N/m, b = 1 kg/s, h = 1, q_rest = 0.5 m, m_a = 0 kg, gamma = 0 kg/m
    (``underwater``: m_a = 1 kg, gamma = 0.2 kg/m), q0 = 0.5 m, qdot0 = 0 m/s.
    """
    return dict(_DEFAULTS[as_model(model)])


def _coerce(name: str, value: object, default: Number) -> Number:
    """``value`` as the default's type; ModelError naming ``name`` if it is not such a number."""
    try:
        number = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ModelError(f"{name} = {value!r} is not a number") from None
    if isinstance(default, int):
        require_finite(name, number)
        if not number.is_integer():
            raise ModelError(f"{name} = {value!r} must be an integer")
        return int(number)
    return number


def _resolve(model: ReferenceModel, overrides: Mapping[str, object] | None) -> dict[str, Number]:
    defaults = _DEFAULTS[model]
    values = dict(defaults)
    for name, value in (overrides or {}).items():
        if name not in defaults:
            raise UnknownParameter(model, name, tuple(defaults))
        values[name] = _coerce(name, value, defaults[name])
    return values


# --- the ODE systems, as smooth pieces between the kinks of the field --------------------------

@dataclass(frozen=True)
class _Exit:
    """Where a region ends: q crosses ``position`` upwards (or downwards); continue in ``target``."""

    position: float
    upward: bool
    target: int

    def excess(self, q: float) -> float:
        """How far q is beyond the boundary (> 0 once it has left)."""
        return q - self.position if self.upward else self.position - q


@dataclass(frozen=True, eq=False)
class _Region:
    """A range of q in which the field felt by the body is a smooth function of (q, t)."""

    rhs: Callable[[float, np.ndarray], np.ndarray]
    exits: tuple[_Exit, ...] = ()
    outside: bool = False   #: q is outside [0, L] here (the field is read at the nearest end)


@dataclass(frozen=True, eq=False)
class _Problem:
    """One assembled ODE system; the body's (q, q') are always the last two states."""

    y0: np.ndarray
    regions: tuple[_Region, ...]
    first_region: int
    felt: Callable[[float, np.ndarray], float]   #: u_q at (t, state), straight from the physics
    #: must stay > 0 along the solution (checked after every step), else ``violation(t)`` is raised
    margin: Callable[[float, np.ndarray], float] | None = None
    violation: Callable[[float], Exception] | None = None
    domain: tuple[float, float] | None = None
    rule: advection.Outside | None = None
    jac_sparsity: np.ndarray | None = None


def _pick(values: Mapping[str, Number], names: tuple[str, ...]) -> dict[str, Number]:
    return {name: values[name] for name in names}


def _body_of(values: Mapping[str, Number]) -> tuple[body.BodyParams, np.ndarray]:
    params = body.BodyParams(**_pick(values, _BODY_NAMES))
    y0 = np.array([require_finite("q0", values["q0"]), require_finite("qdot0", values["qdot0"])])
    return params, y0


def _body_rhs(params: body.BodyParams,
              read: Callable[[float, float], float]) -> Callable[[float, np.ndarray], np.ndarray]:
    """Right-hand side (q' = qdot, qdot' = acceleration) with the field u = read(t, q)."""
    def rhs(t: float, y: np.ndarray) -> np.ndarray:
        return np.array([y[1], body.acceleration(y[0], y[1], read(t, y[0]), params)])
    return rhs


def _piecewise_regions(breaks: np.ndarray, make_rhs: Callable[[int], Callable]) -> tuple[_Region, ...]:
    """Regions 0 (q < breaks[0]), 1..len-1 (between consecutive breaks), len (q > breaks[-1])."""
    last = len(breaks)
    regions = []
    for r in range(last + 1):
        exits = []
        if r > 0:
            exits.append(_Exit(float(breaks[r - 1]), False, r - 1))
        if r < last:
            exits.append(_Exit(float(breaks[r]), True, r + 1))
        regions.append(_Region(rhs=make_rhs(r), exits=tuple(exits), outside=r in (0, last)))
    return tuple(regions)


def _region_of(q: float, breaks: np.ndarray) -> int:
    """The region (numbered as in ``_piecewise_regions``) that holds q; a q on a break counts
    as the region above it (except the last break, which closes the last inner region)."""
    if q < breaks[0]:
        return 0
    if q > breaks[-1]:
        return len(breaks)
    return min(int(np.searchsorted(breaks, q, side="right")), len(breaks) - 1)


def _fluid_of(values: Mapping[str, Number]) -> advection.AdvectionParams:
    """The fluid's parameters; two-way coupling's F = h u_q uses the body's h (one parameter for both)."""
    return advection.AdvectionParams(**_pick(values, _FLUID_NAMES), h=values["h"])


def _pde_ode(values: Mapping[str, Number], start: float) -> _Problem:
    fluid = _fluid_of(values)
    scheme = fluid_models.mol(fluid)   # linear advection or Burgers: the FMU's own rates
    the_sink = advection.Sink(fluid) if fluid.two_way else None   # the same sink for every equation
    params, body0 = _body_of(values)
    advection.clamp_position(body0[0], fluid.L, fluid.outside)  # outside = 1 refuses a q0 outside
    grid, dx = fluid.grid, fluid.dx

    def reader(r: int) -> Callable[[np.ndarray, float], float]:
        if r == 0 or r == fluid.n:          # outside: the nearest end's node (the clamp rule)
            end = 0.0 if r == 0 else fluid.L
            return lambda nodes, q: advection.interpolate(nodes, dx, end)
        lo, hi = float(grid[r - 1]), float(grid[r])

        def read(nodes: np.ndarray, q: float) -> float:
            x = min(max(q, lo), hi)
            value = advection.interpolate(nodes, dx, x)
            if x != q:   # a trial stage beyond the cell: continue the cell's straight line
                slope = (advection.interpolate(nodes, dx, hi) - advection.interpolate(nodes, dx, lo)) / (hi - lo)
                value += slope * (q - x)
            return value
        return read

    def sink(r: int) -> Callable[[float], np.ndarray]:
        """The state part sigma of the interpolation weights in region r, as a function of q
        (the cell's straight line, also for a trial stage beyond it, as ``reader``)."""
        if r == 0 or r == fluid.n:
            fixed = the_sink.weights(0.0 if r == 0 else fluid.L)[1]   # type: ignore[union-attr]
            return lambda q: fixed
        i = r - 1

        def sigma(q: float) -> np.ndarray:
            theta = (q - float(grid[i])) / dx
            return the_sink.weights_in_cell(i, 1.0 - theta, theta)[1]   # type: ignore[union-attr]
        return sigma

    def make_rhs(r: int) -> Callable[[float, np.ndarray], np.ndarray]:
        read = reader(r)
        sigma = sink(r) if the_sink is not None else None

        def rhs(t: float, y: np.ndarray) -> np.ndarray:
            nodes = advection.nodes_with_inflow(y[:-2], t, fluid)
            dy = np.empty_like(y)
            dy[:-2] = scheme.rates(nodes)
            u_q = read(nodes, y[-2])
            if sigma is not None:   # the body's momentum F = h u_q taken out of the fluid
                dy[:-2] += the_sink.beta * u_q * sigma(y[-2])   # type: ignore[union-attr]
            dy[-2] = y[-1]
            dy[-1] = body.acceleration(y[-2], y[-1], u_q, params)
            return dy
        return rhs

    def felt(t: float, y: np.ndarray) -> float:
        x = advection.clamp_position(y[-2], fluid.L, advection.Outside.CLAMP)[0]
        return advection.interpolate(advection.nodes_with_inflow(y[:-2], t, fluid), dx, x)

    n_fluid = fluid.n - 1
    sparsity = np.zeros((n_fluid + 2, n_fluid + 2), dtype=bool)
    idx = np.arange(n_fluid)
    sparsity[idx, idx] = True             # upwind: du_i/dt depends on u_i and u_{i-1}
    sparsity[idx[1:], idx[:-1]] = True
    sparsity[-2, -1] = True               # q' = qdot
    sparsity[-1, :] = True                # qdot' reads the field wherever q is
    if the_sink is not None:
        sparsity[:n_fluid, :-1] = True    # the sink: any node, wherever q is, and q itself
    burgers_mol = scheme if isinstance(scheme, burgers.BurgersMOL) else None
    if burgers_mol is not None:
        sparsity[idx[:-1], idx[1:]] = True   # Godunov (either direction) and viscosity: u_{i+1} too
    return _Problem(y0=np.concatenate([fluid.initial_states(), body0]),
                    regions=_piecewise_regions(grid, make_rhs), first_region=_region_of(body0[0], grid),
                    felt=felt, domain=(0.0, fluid.L), rule=fluid.outside, jac_sparsity=sparsity,
                    margin=None if burgers_mol is None else burgers_mol.inflow_margin,
                    violation=None if burgers_mol is None else burgers.reversal)


def _characteristics(values: Mapping[str, Number], start: float) -> _Problem:
    fluid = advection.AdvectionParams(**_pick(values, _EXACT_FIELD_NAMES))
    params, y0 = _body_of(values)
    advection.clamp_position(y0[0], fluid.L, fluid.outside)
    if start < 0.0:
        raise ModelError(f"start = {start!r}: the characteristics model needs start >= 0 "
                         "(exact_field is the field that was zero up to t = 0)")

    def field_at(x: float, t: float) -> float:
        if t - x / fluid.v < start:   # the front of the field released at `start` is not there yet
            return fluid.U0
        return float(advection.exact_field(x, t, fluid.v, fluid.A, fluid.omega, fluid.U0))

    breaks = np.array([0.0, fluid.L])

    def make_rhs(r: int) -> Callable[[float, np.ndarray], np.ndarray]:
        if r == 1:   # inside; a trial stage just beyond an end reads the smooth continuation
            return _body_rhs(params, lambda t, q: field_at(q, t))
        end = 0.0 if r == 0 else fluid.L
        return _body_rhs(params, lambda t, q: field_at(end, t))

    def felt(t: float, y: np.ndarray) -> float:
        return field_at(advection.clamp_position(y[-2], fluid.L, advection.Outside.CLAMP)[0], t)

    return _Problem(y0=y0, regions=_piecewise_regions(breaks, make_rhs),
                    first_region=_region_of(y0[0], breaks), felt=felt, domain=(0.0, fluid.L),
                    rule=fluid.outside)


def _travelling(values: Mapping[str, Number], start: float) -> _Problem:
    field_params = wave.WaveParams(**_pick(values, _WAVE_NAMES))
    params, y0 = _body_of(values)

    def read(t: float, q: float) -> float:
        return float(wave.travelling_wave(q, t, field_params))

    return _Problem(y0=y0, regions=(_Region(rhs=_body_rhs(params, read)),), first_region=0,
                    felt=lambda t, y: read(t, y[-2]))


_BUILDERS: dict[ReferenceModel, Callable[[Mapping[str, Number], float], _Problem]] = {
    ReferenceModel.PDE_ODE: _pde_ode,
    ReferenceModel.CHARACTERISTICS: _characteristics,
    ReferenceModel.TRAVELLING_WAVE: _travelling,
    ReferenceModel.UNDERWATER: _travelling,
}


# --- integration ---------------------------------------------------------------------------------

#: solve_ivp's method registry; ``solve`` also accepts an ``OdeSolver`` subclass.
METHODS: dict[str, type[integrate.OdeSolver]] = {
    "RK23": integrate.RK23, "RK45": integrate.RK45, "DOP853": integrate.DOP853,
    "Radau": integrate.Radau, "BDF": integrate.BDF, "LSODA": integrate.LSODA,
}

_ROOT_XTOL = 1e-14   #: s; event times (kinks, extremes) are located to about this
_MAX_STALLS = 20     #: region changes in a row without progress in t before giving up


def _solver_class(method: str | type[integrate.OdeSolver]) -> type[integrate.OdeSolver]:
    if isinstance(method, str):
        try:
            return METHODS[method]
        except KeyError:
            raise ValueError(f"unknown method {method!r} (known: {', '.join(METHODS)})") from None
    if isinstance(method, type) and issubclass(method, integrate.OdeSolver):
        return method
    raise TypeError(f"method must be a name or an OdeSolver subclass, not {method!r}")


def _root(fn: Callable[[float], float], a: float, b: float) -> float:
    return float(optimize.brentq(fn, a, b, xtol=_ROOT_XTOL))


def _first_exit(exits: tuple[_Exit, ...], sol: integrate.DenseOutput, t_old: float,
                t_new: float) -> tuple[float, _Exit] | None:
    """The earliest boundary crossing inside the step [t_old, t_new], if q ends up beyond one."""
    q_new = float(sol(t_new)[-2])
    best: tuple[float, _Exit] | None = None
    for ex in exits:
        if ex.excess(q_new) <= 0.0:
            continue
        if ex.excess(float(sol(t_old)[-2])) >= 0.0:
            t_cross = t_old
        else:
            t_cross = _root(lambda s, ex=ex: ex.excess(float(sol(s)[-2])), t_old, t_new)
        if best is None or t_cross < best[0]:
            best = (t_cross, ex)
    return best


@dataclass
class _Run:
    """What the integration loop collects."""

    ts: list[float]
    pieces: list[integrate.DenseOutput] = field(default_factory=list)
    nfev: int = 0
    restarts: int = 0
    q_min: float = math.inf
    q_max: float = -math.inf
    time_outside: float = 0.0

    def add(self, sol: integrate.DenseOutput, t_old: float, t_end: float, outside: bool) -> None:
        """Record a smooth piece of the solution on [t_old, t_end] and the extremes of q in it."""
        self.ts.append(t_end)
        self.pieces.append(sol)
        if outside:
            self.time_outside += t_end - t_old
        qs = [float(sol(t_old)[-2]), float(sol(t_end)[-2])]
        qdot_old, qdot_end = float(sol(t_old)[-1]), float(sol(t_end)[-1])
        if qdot_old * qdot_end < 0.0:   # q' = 0 inside the piece: an extreme of q
            qs.append(float(sol(_root(lambda s: float(sol(s)[-1]), t_old, t_end))[-2]))
        self.q_min = min(self.q_min, *qs)
        self.q_max = max(self.q_max, *qs)


def _integrate(problem: _Problem, start: float, stop: float, solver_cls: type[integrate.OdeSolver],
               rtol: float, atol: float) -> _Run:
    """Integrate region by region: within a region the right-hand side is smooth; at each
    boundary crossing (located by root finding on the dense output) the integration restarts in
    the neighbouring region from the crossing state, with q set exactly onto the boundary."""
    options: dict[str, object] = {}
    if problem.jac_sparsity is not None and solver_cls in (integrate.Radau, integrate.BDF):
        options["jac_sparsity"] = problem.jac_sparsity
    run = _Run(ts=[start])
    t, y, r = start, problem.y0.astype(float), problem.first_region
    first_step: float | None = None
    stalls = 0
    while True:
        region = problem.regions[r]
        solver = solver_cls(region.rhs, t, y, stop, rtol=rtol, atol=atol, first_step=first_step,
                            **options)
        hit = None
        while hit is None and solver.status == "running":
            message = solver.step()
            if solver.status == "failed":
                raise ModelError(f"integration failed at t = {solver.t!r}: {message}")
            t_old, t_new = solver.t_old, solver.t
            sol = solver.dense_output()
            if problem.margin is not None and not problem.margin(t_new, solver.y) > 0:
                margin = problem.margin
                raise problem.violation(_root(lambda s: margin(s, sol(s)), t_old, t_new))  # type: ignore[misc]
            hit = _first_exit(region.exits, sol, t_old, t_new)
            t_end = t_new if hit is None else hit[0]
            if t_end > t_old:
                run.add(sol, t_old, t_end, region.outside)
            first_step = t_new - t_old
        run.nfev += solver.nfev
        if hit is None:
            return run
        t_hit, ex = hit
        stalls = stalls + 1 if t_hit == t else 0
        if stalls > _MAX_STALLS:
            raise ModelError(f"integration stalls at t = {t!r} on the kink at q = {ex.position!r}")
        y = np.array(sol(t_hit), dtype=float)
        y[-2] = ex.position
        t, r = t_hit, ex.target
        run.restarts += 1
        if problem.regions[r].outside and problem.rule is advection.Outside.ERROR:
            low, high = problem.domain  # type: ignore[misc]
            raise ModelError(f"q leaves the fluid domain [{low!r}, {high!r}] at t = {t:.9g} s "
                             "(outside = 1: error; outside = 0 reads the nearest end)")
        if t >= stop:
            return run
        first_step = min(first_step, stop - t)  # type: ignore[type-var]


# --- the solution --------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class ReferenceSolution:
    """A solved reference model with dense output on [t0, t1].

    ``dense(t)`` returns the whole state at t (shape (n_states,) or (n_states, len(t))); the
    body's q (m) and q' (m/s) are the last two rows (``pde-ode``: the n - 1 fluid nodes first).
    ``q_min``/``q_max`` are the extremes of q over [t0, t1] (m; located where q' = 0).
    ``domain`` is (0, L) for the fluid models, None for the wave models (no domain, no clamp);
    ``time_outside`` is the time (s) the body spent outside it, reading the nearest end's value.
    ``restarts`` counts the kinks crossed (each one restarts the integrator).
    """

    model: ReferenceModel
    parameters: Mapping[str, Number]
    t0: float
    t1: float
    dense: Callable[[float | np.ndarray], np.ndarray] = field(repr=False)
    q_min: float
    q_max: float
    domain: tuple[float, float] | None
    time_outside: float
    method: str
    rtol: float
    atol: float
    nfev: int
    restarts: int
    wall_s: float
    felt: Callable[[float, np.ndarray], float] = field(repr=False)  #: u_q from (t, state)

    @property
    def excursion(self) -> float:
        """How far (m) q went beyond the domain (0 if it stayed inside or there is no domain)."""
        if self.domain is None:
            return 0.0
        low, high = self.domain
        return max(0.0, low - self.q_min, self.q_max - high)

    def fluid_params(self) -> advection.AdvectionParams:
        """The fluid's parameters (``pde-ode`` only; ConfigurationError for the other models)."""
        if self.model is not ReferenceModel.PDE_ODE:
            raise ConfigurationError(f"model {self.model.value!r} has no MOL field (only pde-ode has)")
        return _fluid_of(self.parameters)

    def field(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(x, u): the grid (m) and the field at every node, inflow node 0 included, one row per
        time (``pde-ode`` only)."""
        params = self.fluid_params()
        t = np.atleast_1d(np.asarray(times, dtype=float))
        states = np.asarray(self.dense(t)).reshape(-1, t.size)[: params.n - 1]
        return params.grid, np.array([advection.nodes_with_inflow(states[:, j], tj, params)
                                      for j, tj in enumerate(t)])

    def sample(self, times: np.ndarray | float) -> dict[str, np.ndarray]:
        """Arrays 'q' (m), 'qdot' (m/s) and 'u_q' (the field value the body feels) at ``times``.

        ``times`` must lie in [t0, t1] (a dense output does not extrapolate honestly).
        """
        t = np.atleast_1d(np.asarray(times, dtype=float))
        if t.size == 0:
            return {"q": np.zeros(0), "qdot": np.zeros(0), "u_q": np.zeros(0)}
        slack = 1e-12 * max(1.0, abs(self.t0), abs(self.t1))
        if not (t.min() >= self.t0 - slack and t.max() <= self.t1 + slack):
            raise ValueError(f"times span [{t.min()!r}, {t.max()!r}], outside the solved interval "
                             f"[{self.t0!r}, {self.t1!r}]")
        t = np.clip(t, self.t0, self.t1)
        y = np.asarray(self.dense(t)).reshape(-1, t.size)
        u_q = np.array([self.felt(float(tj), y[:, j]) for j, tj in enumerate(t)])
        return {"q": y[-2].copy(), "qdot": y[-1].copy(), "u_q": u_q}


def solve(model: ReferenceModel | str, stop: float, start: float = 0.0,
          overrides: Mapping[str, object] | None = None, rtol: float = 1e-10, atol: float = 1e-12,
          method: str | type[integrate.OdeSolver] = "DOP853") -> ReferenceSolution:
    """Integrate ``model`` from ``start`` to ``stop`` (s) at tight tolerance, with dense output.

    The ODE system (see the module docstring for each model's u_q):

        pde-ode:  du_i/dt = -v (u_i - u_{i-1}) / dx  [- (h u_q / mu) sigma_i / dx with two_way = 1],
                  i = 1..n-1,  u_0 = U(t) = U0 + A sin(-omega t), sigma the interpolation weights at q
                  (equation 1, 2: the Burgers MOL, burgers.BurgersMOL.rates, instead of upwind)
                  q' = qdot,  (m + m_a) qdot' = -k (q - q_rest) - b qdot + h u_q - gamma qdot |qdot|
        others:   the body line only.

    Initial state at ``start``: q0, qdot0 and the field u = U0 (0 by default). ``overrides`` maps parameter names
    (see ``parameters(model)``) to values; an unknown name raises ``UnknownParameter``, a bad
    value ``ModelError``. With ``outside = 1`` the solve raises ``ModelError`` at the time q
    leaves [0, L].

    ``method`` names one of solve_ivp's solvers (``METHODS``) or is an ``OdeSolver`` subclass;
    the solver is driven step by step as solve_ivp does, but restarted at every kink of the field
    in q (each grid node for ``pde-ode``, each end of [0, L] for ``characteristics``), so every
    step integrates a smooth right-hand side. Radau and BDF get the pde-ode Jacobian's sparsity.
    """
    model = as_model(model)
    start, stop = float(start), float(stop)
    if not (math.isfinite(start) and math.isfinite(stop) and stop > start):
        raise ModelError(f"need finite start < stop, got start = {start!r}, stop = {stop!r}")
    solver_cls = _solver_class(method)
    values = _resolve(model, overrides)
    problem = _BUILDERS[model](values, start)

    began = time.perf_counter()
    run = _integrate(problem, start, stop, solver_cls, rtol, atol)
    wall_s = time.perf_counter() - began
    return ReferenceSolution(
        model=model, parameters=MappingProxyType(values), t0=start, t1=stop,
        dense=integrate.OdeSolution(run.ts, run.pieces), q_min=run.q_min, q_max=run.q_max,
        domain=problem.domain, time_outside=run.time_outside, method=solver_cls.__name__,
        rtol=rtol, atol=atol, nfev=run.nfev, restarts=run.restarts, wall_s=wall_s,
        felt=problem.felt,
    )
