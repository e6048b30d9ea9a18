"""FMU ``TravellingWave``: the paper's analytic wave u(q, t) = A sin(kappa q - omega t) (eq. 10).

Input ``q`` (m); output ``u_q`` (direct feedthrough from q), with its time derivatives at a
fixed q of orders 1 and 2 (``physics.wave.wave_time_derivative``). No state; equations in
``fmus/physics/wave.py``.
"""

from __future__ import annotations

from .model_base import Model
from .physics import wave
from .physics.errors import require_finite


class TravellingWaveModel(Model):
    """Analytic travelling wave read at the body's position."""

    description = "Travelling wave u_q = A sin(kappa q - omega t)"
    output_dependencies = {"u_q": ("q",)}

    def declare(self) -> None:
        defaults = wave.WaveParams()
        self.input("q", 0.5, "Position where the wave is read, m", "m")
        self.output("u_q", self._u_q, "Wave value at q, direct feedthrough from q", "1")
        self.parameter("A", defaults.A, "Amplitude", unit="1")
        self.parameter("omega", defaults.omega, "Angular frequency, rad/s", unit="rad/s")
        self.parameter("kappa", defaults.kappa, "Wavenumber, rad/m (the exact advection wave has omega / v)",
                       unit="rad/m")

    def build_model(self) -> None:
        self.params = wave.WaveParams(A=self.A, omega=self.omega, kappa=self.kappa)

    def initial_state(self) -> None:
        pass

    def _u_q(self) -> float:
        return wave.travelling_wave(require_finite("q", self.q), self.time, self.params)

    def step(self, t: float, H: float) -> None:
        require_finite("q", self.q)

    def derivative_orders(self) -> dict[str, int]:
        return {"u_q": self.max_output_derivative_order}

    def output_derivative(self, name: str, order: int) -> float:
        return float(wave.wave_time_derivative(require_finite("q", self.q), self.time, self.params, order))
