"""FMU ``TravellingWave``: the paper's analytic wave u(q, t) = A sin(kappa q - omega t) (eq. 10).

Input ``q`` (m); output ``u_q`` (direct feedthrough from q). No state; equations in
``fmus/physics/wave.py``.
"""

import importlib

# The support package travels inside the FMU under a name unique to it (fmus/build.py).
_support = importlib.import_module(f"{__name__}_support")
wave = _support.physics.wave
require_finite = _support.physics.errors.require_finite


class TravellingWave(_support.slave_base.ProjectSlave):
    """Analytic travelling wave read at the body's position."""

    author = "cosim-pde-ode project"
    description = "Travelling wave u_q = A sin(kappa q - omega t)"
    output_dependencies = {"u_q": ("q",)}

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        defaults = wave.WaveParams()
        self.input("q", 0.5, "Position where the wave is read, m", "m")
        self.output("u_q", self._u_q, "Wave value at q, direct feedthrough from q", "1")
        self.parameter("A", defaults.A, "Amplitude", unit="1")
        self.parameter("omega", defaults.omega, "Angular frequency, rad/s", unit="rad/s")
        self.parameter("kappa", defaults.kappa, "Wavenumber, rad/m (the exact advection wave has omega / v)",
                       unit="rad/m")
        self.build_model()

    def build_model(self):
        self.params = wave.WaveParams(A=self.A, omega=self.omega, kappa=self.kappa)

    def initial_state(self):
        pass

    def _u_q(self):
        return wave.travelling_wave(require_finite("q", self.q), self.time, self.params)

    def step(self, t, H):
        require_finite("q", self.q)
