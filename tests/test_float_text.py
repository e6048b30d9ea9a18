"""``orchestrator._float_text.csv_rows`` (orchestrator/float_text.c) against Python's own
``"%.17g" % value``, character for character: random bit patterns (every exponent, sign,
subnormals, NaNs) and the cases a 17-digit formatter gets wrong first (powers of ten and their
neighbours, exact decimal ties at the 17th digit, integers, subnormals, zeros, infinities, the
largest double); its input checks; and the run CSV and ``write_csv`` against the Python path
they replace. The reference is CPython's dtoa, an independent implementation: no tolerance,
the text must be identical."""

from __future__ import annotations

import array
from decimal import Decimal
from pathlib import Path

import numpy as np
import pytest

from orchestrator._float_text import csv_rows
from orchestrator.master.variable_types import REAL, REAL_CSV
from orchestrator.results import write_csv

from .test_cli import RUN_HEADERS, build_dir, cli  # noqa: F401 (build_dir is a fixture)

SEED = 20261220
MAX = np.finfo(np.float64).max
TINY = np.finfo(np.float64).smallest_subnormal


def python_rows(table: np.ndarray) -> str:
    """The Python path ``csv_rows`` replaces: one printf format per row."""
    row = ",".join([REAL_CSV] * table.shape[1]) + "\n"
    return "".join(row % tuple(values) for values in table.tolist())


def assert_formats_like_python(values: np.ndarray) -> None:
    values = np.asarray(values, dtype=np.float64).ravel()
    ours = csv_rows(values.reshape(-1, 1)).split("\n")
    assert ours[-1] == ""
    theirs = [REAL_CSV % v for v in values.tolist()]
    wrong = [(v.hex(), a, b) for v, a, b in zip(values.tolist(), ours, theirs) if a != b]
    assert not wrong, f"{len(wrong)} of {len(values)} differ (hex, ours, Python): {wrong[:5]}"
    assert len(ours) == len(values) + 1


def with_neighbours(values: np.ndarray) -> np.ndarray:
    """Each value, the doubles on either side of it, and all of them negated."""
    values = np.asarray(values, dtype=np.float64)
    with np.errstate(over="ignore"):  # beside the largest double: inf
        near = np.concatenate([values, np.nextafter(values, np.inf), np.nextafter(values, -np.inf)])
    return np.concatenate([near, -near])


@pytest.mark.slow
def test_random_bit_patterns_format_as_python_does() -> None:
    """10^6 doubles from uniform 64-bit patterns: every exponent equally likely, 1 in 2048 a
    NaN or infinity, 1 in 2048 subnormal; in 2-D rows of 8 as write_csv passes them."""
    bits = np.random.default_rng(SEED).integers(0, 2**64, size=10**6, dtype=np.uint64, endpoint=False)
    table = bits.view(np.float64).reshape(-1, 8)
    assert csv_rows(table) == python_rows(table)


def test_ordinary_values_format_as_python_does() -> None:
    """What runs write: multiples of a step, uniform in [0, 1), normal around 0, tiny residuals."""
    rng = np.random.default_rng(SEED + 1)
    assert_formats_like_python(np.concatenate([
        np.arange(20001) * 0.01, rng.random(10**5), rng.normal(size=10**5),
        rng.normal(size=10**4) * 1e-17, np.arange(1, 2001) / 7]))


def test_powers_of_ten_and_their_neighbours() -> None:
    """10^k for k = -330 .. 310 (0 below 5e-324, inf above the largest double), a few of their
    multiples, and the doubles next to each: where the digit count changes and where rounding
    carries to the next power."""
    powers = np.array([float(f"1e{k}") for k in range(-330, 311)])
    with np.errstate(over="ignore"):  # the multiples of 1e308 and 1e309: inf
        multiples = np.concatenate([powers * m for m in (2.0, 5.0, 9.0, 9.5, 9.999999999999999)])
    assert_formats_like_python(with_neighbours(np.concatenate([powers, multiples])))


def test_integers_up_to_two_to_the_64_and_near_1e17() -> None:
    """2^n and 2^n +- 1 (rounded to doubles) for n <= 64, every double within 2000 spacings of
    1e17 (where %g switches to the exponent form) and of 1e16, and small integers."""
    powers = [float(2**n + d) for n in range(65) for d in (-1, 0, 1)]
    near_1e17 = 1e17 + np.arange(-2000, 2001) * 16.0  # the spacing is 16 in [2^56, 2^57)
    near_1e16 = 1e16 + np.arange(-2000, 2001) * 2.0  # 1 below 2^53 (9.007e15), 2 above
    assert_formats_like_python(with_neighbours(np.concatenate([powers, near_1e17, near_1e16,
                                                               np.arange(10001.0)])))


def exact_ties(per_exponent: int) -> np.ndarray:
    """Doubles whose exact decimal expansion has 18 significant digits, the last a 5: exact
    ties at the 17th digit (round half to even). m / 2^q (m odd) has q decimal places and
    the digits of m * 5^q: 18 of them for m in [10^17 / 5^q, 10^18 / 5^q), q = 2 .. 25."""
    rng = np.random.default_rng(SEED + 2)
    ties = []
    for q in range(2, 26):
        low, high = -(-10**17 // 5**q), min(10**18 // 5**q, 2**53)
        for m in {int(v) | 1 for v in rng.integers(low, high, size=per_exponent)} | {low | 1, (high - 1) | 1}:
            if low <= m < high:
                ties.append(m / 2**q)  # exact: m < 2^53
    return np.array(ties)


def test_exact_ties_at_the_17th_digit_round_half_to_even() -> None:
    ties = exact_ties(300)
    digits = [Decimal(v).as_tuple().digits for v in ties.tolist()]
    assert all(len(d) == 18 and d[-1] == 5 for d in digits)  # the construction is right
    assert {d[-2] % 2 for d in digits} == {0, 1}  # both directions of the tie rule are tested
    assert_formats_like_python(with_neighbours(ties))


def test_subnormals_zeros_infinities_nans_and_the_extremes() -> None:
    rng = np.random.default_rng(SEED + 3)
    subnormal_bits = np.concatenate([np.arange(1, 5000, dtype=np.uint64),
                                     rng.integers(1, 2**52, size=10**4, dtype=np.uint64),
                                     np.uint64(2**52) - np.arange(1, 1000, dtype=np.uint64)])
    nan_bits = np.array([0x7FF8000000000000, 0xFFF8000000000000, 0x7FF0000000000001,
                         0xFFFFFFFFFFFFFFFF, 0x7FF4000000000000], dtype=np.uint64)
    special = [0.0, -0.0, np.inf, -np.inf, np.nan, TINY, 2 * TINY, MAX, -MAX,
               np.finfo(np.float64).tiny, 1.0, 0.1, 0.3, 1 / 3, 2 / 3, 0.49999999999999994]
    assert_formats_like_python(np.concatenate([
        with_neighbours(subnormal_bits.view(np.float64)), nan_bits.view(np.float64),
        with_neighbours(special)]))
    assert csv_rows(np.array([[0.0, -0.0, np.inf, -np.inf, np.nan, TINY, MAX]])) == \
        "0,-0,inf,-inf,nan,4.9406564584124654e-324,1.7976931348623157e+308\n"


def test_rows_columns_and_empty_tables() -> None:
    table = np.arange(12.0).reshape(3, 4) / 8
    assert csv_rows(table) == "0,0.125,0.25,0.375\n0.5,0.625,0.75,0.875\n1,1.125,1.25,1.375\n"
    assert csv_rows(np.empty((0, 3))) == ""
    assert csv_rows(np.empty((2, 0))) == "\n\n"  # as ",".join([]) + "\n" per row


def test_any_buffer_of_doubles_is_accepted() -> None:
    values = array.array("d", [0.5, -1e-300, 3.0, 1e300, 7.25, 0.1])
    assert csv_rows(memoryview(values).cast("B").cast("d", [2, 3])) == "0.5,-1e-300,3\n" \
        "1.0000000000000001e+300,7.25,0.10000000000000001\n"


@pytest.mark.parametrize(("table", "error", "message"), [
    ([[1.0, 2.0]], TypeError, "got list"),
    (3.0, TypeError, "got float"),
    (b"12345678", TypeError, "format 'B'"),
    (np.ones((2, 2), dtype=np.float32), TypeError, "format 'f'"),
    (np.ones((2, 2), dtype=np.int64), TypeError, "float64"),
    (np.ones((2, 2), dtype=">f8"), TypeError, "format '>d'"),
    (np.ones(4), ValueError, "got 1 dimensions"),
    (np.ones((2, 2, 2)), ValueError, "got 3 dimensions"),
    (np.ones((4, 4))[:, ::2], ValueError, "C-contiguous"),
    (np.asfortranarray(np.ones((3, 2))), ValueError, "C-contiguous"),
])
def test_bad_input_is_refused_with_a_clear_error(table: object, error: type, message: str) -> None:
    with pytest.raises(error, match=message.replace("(", r"\(")):
        csv_rows(table)


def test_a_run_csv_is_what_the_python_path_writes(capsys: pytest.CaptureFixture[str],
                                                  build_dir: Path, tmp_path: Path) -> None:  # noqa: F811
    """``orchestrator run`` (every column Real): the file, byte for byte, is the header and
    the rows the old printf path makes of the same values (17 digits read back exactly)."""
    out = tmp_path / "run.csv"
    assert cli(capsys, build_dir, "run", "advection-msd", "--step", "0.01", "--stop", "2",
               "--output", str(out)).status == 0
    written = out.read_bytes()
    header, _, _ = written.partition(b"\n")
    assert header.decode().split(",") == RUN_HEADERS["advection-msd"]
    table = np.loadtxt(out, delimiter=",", skiprows=1)
    assert table.shape == (201, 8) and np.count_nonzero(table) > 1000
    assert written == header + b"\n" + python_rows(table).encode()


def test_write_csv_matches_the_paths_it_replaces(tmp_path: Path) -> None:
    """Real columns (types given or None) against the old printf rows and numpy's savetxt."""
    rng = np.random.default_rng(SEED + 4)
    columns = [np.arange(50) * 0.1, rng.normal(size=50), rng.normal(size=50) * 1e-20,
               np.arange(50, dtype=np.float32) / 3]  # a Float32 column, widened exactly
    table = np.column_stack([np.asarray(c, dtype=np.float64) for c in columns])
    header = ["time", "a", "b", "c"]
    write_csv(tmp_path / "typed.csv", header, columns, [REAL] * 4)
    write_csv(tmp_path / "untyped.csv", header, columns)
    np.savetxt(tmp_path / "savetxt.csv", table, delimiter=",", header=",".join(header), comments="", fmt=REAL_CSV)
    expected = ",".join(header) + "\n" + python_rows(table)
    assert (tmp_path / "typed.csv").read_text() == expected
    assert (tmp_path / "untyped.csv").read_bytes() == (tmp_path / "savetxt.csv").read_bytes()
