"""The model both test FMUs (Types2, Types3) implement, FMI-free: a ramp state and typed feedthrough.

State: ``x`` (x' = rate (1 + r_in), integrated exactly for a held input) and ``count`` (the
number of steps taken, from ``start_count``). Outputs, every one a pure function of the state,
the inputs and the parameters (so two FMUs of this model give bit-identical values):

- no feedthrough: ``x_out = x``, ``d_out = count / 2`` (a discrete Real);
- feedthrough: ``r_out = r_in + x``, ``i_out = i_in + count``, ``b_out = b_in != (invert xor
  count odd)``, ``s_out = label:count`` (after ``s_in|`` when s_in is not empty);
- echoes: ``*_echo`` is the input itself (a bit-exact view of what the master set).

Inside an FMU this module travels beside the slave script.
"""

from __future__ import annotations

#: Types3's start values of the inputs l_in, u_in (64-bit integers no float64 holds exactly) and a_in
L_START, U_START, A_START = 2**62 + 1, 2**64 - 2**40 + 1, (0.1, 0.2, 0.3)


def step(x: float, count: int, rate: float, r_in: float, H: float) -> tuple[float, int]:
    """The state after a step of H with input r_in held."""
    return x + H * rate * (1.0 + r_in), count + 1


def r_out(r_in: float, x: float) -> float:
    return r_in + x


def i_out(i_in: int, count: int) -> int:
    return i_in + count


def b_out(b_in: bool, count: int, invert: bool) -> bool:
    return bool(b_in) != (bool(invert) != (count % 2 == 1))


def s_out(s_in: str, label: str, count: int) -> str:
    own = f"{label}:{count}"
    return f"{s_in}|{own}" if s_in else own


def d_out(count: int) -> float:
    return count / 2


def add_dependencies(unknowns, attribute: str, keys: dict[str, str], dependencies: dict[str, tuple[str, ...]]) -> None:
    """Write each output's ``dependencies`` (and their kind) into its ModelStructure element
    (pythonfmu and pythonfmu3 write none); ``keys``: variable name -> what ``attribute`` holds
    (FMI 2.0: the 1-based index, FMI 3.0: the value reference)."""
    name_of = {key: name for name, key in keys.items()}
    for unknown in unknowns:
        deps = dependencies.get(name_of[unknown.get(attribute)], ())
        unknown.set("dependencies", " ".join(keys[d] for d in deps))
        if deps:
            unknown.set("dependenciesKind", " ".join("dependent" for _ in deps))
