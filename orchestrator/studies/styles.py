"""How every plotted series looks, chosen in one place: colour, line style and marker.

A coupling scheme's style encodes its parts, so that a reader decodes a line without the
legend once the code is known, and no two schemes look alike:

- colour: the algorithm and the extrapolation order k (one hue per pair), dark for the ordered
  exchange, light for the naive one;
- line style: the exchange (solid ordered, dashed naive), long dashes where the inputs are set
  as polynomials (``on``), dotted where they are held as step averages (``off``), dash-dot-dot
  for an adaptive step;
- marker: the algorithm (circle Jacobi, triangle Gauss-Seidel), filled for the ordered
  exchange, larger and hollow for the naive one (so that a naive series lying on its ordered
  twin, as with Gauss-Seidel and the hold, still shows); adaptive series get squares,
  diamonds, ... one per way of controlling the step.

The paper's models and the monolithic-against-co-simulation pairs have their own entries.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from ..master.algorithms import Algorithm
from ..master.exchange import ExchangeMode, InputPolynomial

if TYPE_CHECKING:
    from .study import Scheme

#: The field u is a flow velocity: with Burgers, u_t + (u^2/2)_x = nu u_xx and nu in m^2/s.
FIELD_UNIT = "m/s"

#: (dark, light) colour per algorithm and extrapolation order (matplotlib's tab20 pairs).
_HUES: dict[Algorithm, tuple[tuple[str, str], ...]] = {
    Algorithm.JACOBI: (("#1f77b4", "#7fb2e0"), ("#ff7f0e", "#ffb873"), ("#2ca02c", "#86d47c")),
    Algorithm.GAUSS_SEIDEL: (("#d62728", "#f28e8d"), ("#9467bd", "#c5b0d5"), ("#8c564b", "#c49c94")),
}
_MARKERS = {Algorithm.JACOBI: "o", Algorithm.GAUSS_SEIDEL: "^"}
_LINESTYLES: dict[tuple[ExchangeMode, InputPolynomial], Any] = {
    (ExchangeMode.ORDERED, InputPolynomial.AUTO): "-",
    (ExchangeMode.NAIVE, InputPolynomial.AUTO): (0, (5, 2)),
    (ExchangeMode.ORDERED, InputPolynomial.ON): (0, (8, 2)),
    (ExchangeMode.NAIVE, InputPolynomial.ON): (0, (8, 2, 2, 2)),
    (ExchangeMode.ORDERED, InputPolynomial.OFF): (0, (1, 1.5)),
    (ExchangeMode.NAIVE, InputPolynomial.OFF): (0, (3, 1.5, 1, 1.5)),
}
#: Markers of adaptive series, one per way of controlling the step (estimator, ripple, ...).
_ADAPTIVE_MARKERS = ("s", "D", "P", "X", "v", "*", "h", "<", ">")
_ADAPTIVE_LINESTYLE = (0, (6, 2, 1, 2, 1, 2))
#: Colours of further series (extrapolation orders beyond the table, the paper's models).
_PALETTE = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
            "#bcbd22", "#17becf")


@dataclass(frozen=True)
class Style:
    """A series' look, as matplotlib keyword arguments via ``kwargs()``."""

    color: str
    linestyle: Any = "-"
    marker: str | None = None
    linewidth: float = 1.5
    markersize: float = 5.0
    filled: bool = True

    def kwargs(self) -> dict[str, Any]:
        """Keyword arguments for ``Axes.plot``."""
        out: dict[str, Any] = {"color": self.color, "linestyle": self.linestyle, "linewidth": self.linewidth}
        if self.marker is not None:
            out.update(marker=self.marker, markersize=self.markersize)
            if not self.filled:
                out.update(markerfacecolor="none", markeredgewidth=1.3)
        return out


def scheme_style(scheme: Scheme) -> Style:
    """The style of a fixed-step scheme's series (the code: see the module's docstring)."""
    hues = _HUES[scheme.algorithm]
    k = scheme.extrapolation
    if k < len(hues):
        dark, light = hues[k]
    else:  # beyond the table: further palette colours
        dark = light = _PALETTE[(2 * k + list(_HUES).index(scheme.algorithm)) % len(_PALETTE)]
    color = dark if scheme.exchange is ExchangeMode.ORDERED else light
    ordered = scheme.exchange is ExchangeMode.ORDERED
    return Style(color, _LINESTYLES[(scheme.exchange, scheme.input_polynomial)], _MARKERS[scheme.algorithm],
                 markersize=5.0 if ordered else 7.5, filled=ordered)


def adaptive_style(base: Style, index: int) -> Style:
    """The style of the ``index``-th adaptive series of a scheme whose fixed-step style is ``base``."""
    return Style(base.color, _ADAPTIVE_LINESTYLE, _ADAPTIVE_MARKERS[index % len(_ADAPTIVE_MARKERS)],
                 linewidth=1.3, markersize=6.0)


def series_colour(index: int) -> str:
    """The ``index``-th colour of a plot's plain series (models, grid sizes)."""
    return _PALETTE[index % len(_PALETTE)]


#: The monolithic reference (thick, solid) and the co-simulation drawn over it (thin, dashed,
#: with sparse markers so that it stays visible where the two coincide).
MONOLITHIC = {"linestyle": "-", "linewidth": 2.2, "alpha": 0.55}
COSIMULATION = {"linestyle": (0, (4, 2)), "linewidth": 1.1, "marker": "o", "markersize": 3.5,
                "markerfacecolor": "white"}
#: How many markers a co-simulation curve carries across the plot.
COSIMULATION_MARKERS = 24
