/* orchestrator._float_text: float64 tables as CSV text, byte-identical to Python's "%.17g".
 *
 * One function, csv_rows(table) -> str. `table` is any object with the buffer protocol that
 * holds doubles ("d"), has 2 dimensions and is C-contiguous (a numpy float64 array of shape
 * (rows, columns), for instance). The result is every row's values, each as "%.17g" % value,
 * joined by "," and followed by "\n": exactly ''.join(','.join('%.17g' % v for v in row) + '\n'
 * for row in table). Anything else raises TypeError (not a buffer, not doubles) or ValueError
 * (not 2-D, not C-contiguous).
 *
 * How a value is formatted. A finite non-zero double is x = m * 2^e with m an integer, shifted
 * so that 2^63 <= m < 2^64. With k = floor(log10 |x|), the 17 significant digits are the
 * integer D = round(|x| * 10^(16 - k)), 10^16 <= D < 10^17 (round half to even on the exact
 * value, as CPython's dtoa does). 10^p is held as a 128-bit mantissa c and an exponent f,
 * 10^p ~ c * 2^f with 2^127 <= c < 2^128, c the exact value where it fits (0 <= p <= 55) and
 * else truncated (the true mantissa is then in (c, c + 1)). The 192-bit product m * c, shifted
 * by -(e + f) bits, gives the integer part of |x| * 10^p and its fraction; where c is
 * truncated the true product lies in (m * c, m * c + m), and the digit is rounded only when
 * that whole interval rounds the same way. An integer x >= 10^17 whose |x| * 10^p is itself an
 * integer (x divisible by 5^-p) is divided exactly instead, since the truncated product would
 * fall just short of it. Zeros are "0" and "-0". The values left undecided (the interval
 * straddles a half or an integer: about 2^-70 of them, none among 10^7 random bit patterns),
 * infinities and NaNs are formatted by CPython's own PyOS_double_to_string(x, 'g', 17, 0,
 * NULL), which is what "%.17g" % x calls. The digits are laid out as %g does: exponent form
 * if k < -4 or k >= 17 (the exponent signed, at least two digits), trailing zeros and a bare
 * decimal point removed.
 *
 * The mantissas of 10^p are computed once per p, on first use, exactly with Python integers
 * (a cache of constants; the GIL is held throughout). Plain C99: 64 x 64 -> 128-bit products
 * from 32-bit halves.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <math.h>
#include <stdint.h>
#include <string.h>

/* The powers of ten a double can need: |x| * 10^(16 - k) with -324 <= k <= 308 and k one off. */
#define POW10_MIN (-300)
#define POW10_MAX 350
#define TEN16 10000000000000000ULL
#define TEN17 100000000000000000ULL
/* The longest field: "-1.2345678901234567e-308" is 24 characters; 1 more for "," or "\n". */
#define FIELD_MAX 25

typedef struct {
    uint64_t hi, lo; /* the mantissa c = hi * 2^64 + lo, 2^127 <= c < 2^128 */
    int exponent;    /* f: 10^p ~ c * 2^f */
    int exact;       /* c * 2^f == 10^p */
    int ready;
} Pow10;

static Pow10 pow10_cache[POW10_MAX - POW10_MIN + 1];

/* a * b as a 128-bit (hi, lo) from 32-bit halves. */
static void
multiply_64(uint64_t a, uint64_t b, uint64_t *hi, uint64_t *lo)
{
    uint64_t a0 = a & 0xffffffffu, a1 = a >> 32, b0 = b & 0xffffffffu, b1 = b >> 32;
    uint64_t p00 = a0 * b0, p01 = a0 * b1, p10 = a1 * b0, p11 = a1 * b1;
    uint64_t middle = (p00 >> 32) + (p01 & 0xffffffffu) + (p10 & 0xffffffffu);
    *lo = (middle << 32) | (p00 & 0xffffffffu);
    *hi = p11 + (p01 >> 32) + (p10 >> 32) + (middle >> 32);
}

static int
leading_zeros_64(uint64_t v) /* v != 0 */
{
    int n = 0;
    while (!(v & 0x8000000000000000ULL)) {
        v <<= 1;
        n++;
    }
    return n;
}

/* The Python int `value` >> `shift` as a uint64_t (it must fit), or -1 with an exception set. */
static int
word_of(PyObject *value, int shift, uint64_t *word)
{
    PyObject *amount = PyLong_FromLong(shift);
    PyObject *shifted = amount == NULL ? NULL : PyNumber_Rshift(value, amount);
    unsigned long long w = shifted == NULL ? 0 : PyLong_AsUnsignedLongLongMask(shifted);
    Py_XDECREF(amount);
    Py_XDECREF(shifted);
    if (shifted == NULL || PyErr_Occurred())
        return -1;
    *word = (uint64_t)w;
    return 0;
}

static long
bit_length(PyObject *value)
{
    PyObject *bits = PyObject_CallMethod(value, "bit_length", NULL);
    long n = bits == NULL ? -1 : PyLong_AsLong(bits);
    Py_XDECREF(bits);
    return n;
}

/* Fill `entry` for 10^p exactly with Python ints: 0 on success, -1 with an exception set. */
static int
compute_pow10(int p, Pow10 *entry)
{
    int result = -1;
    long bits, shift;
    PyObject *ten = PyLong_FromLong(10), *magnitude = PyLong_FromLong(p < 0 ? -p : p);
    PyObject *power = NULL, *mantissa = NULL, *back = NULL, *amount = NULL, *one = NULL,
             *numerator = NULL;
    if (ten == NULL || magnitude == NULL)
        goto done;
    power = PyNumber_Power(ten, magnitude, Py_None); /* 10^|p| */
    if (power == NULL || (bits = bit_length(power)) < 0)
        goto done;
    if (p >= 0) { /* c = 10^p * 2^(128 - bits), floored where that shifts right */
        shift = bits - 128;
        amount = PyLong_FromLong(shift < 0 ? -shift : shift);
        if (amount == NULL)
            goto done;
        mantissa = shift < 0 ? PyNumber_Lshift(power, amount) : PyNumber_Rshift(power, amount);
        back = mantissa == NULL || shift < 0 ? NULL : PyNumber_Lshift(mantissa, amount);
        if (mantissa == NULL || (shift >= 0 && back == NULL))
            goto done;
        entry->exact = shift < 0 ? 1 : PyObject_RichCompareBool(back, power, Py_EQ);
        if (entry->exact < 0)
            goto done;
        entry->exponent = (int)shift;
    }
    else { /* c = floor(2^(127 + bits) / 10^-p): 10^-p < 2^bits is not a power of two */
        one = PyLong_FromLong(1);
        amount = PyLong_FromLong(127 + bits);
        numerator = one == NULL || amount == NULL ? NULL : PyNumber_Lshift(one, amount);
        mantissa = numerator == NULL ? NULL : PyNumber_FloorDivide(numerator, power);
        if (mantissa == NULL)
            goto done;
        entry->exact = 0;
        entry->exponent = (int)-(127 + bits);
    }
    if (word_of(mantissa, 64, &entry->hi) < 0 || word_of(mantissa, 0, &entry->lo) < 0)
        goto done;
    entry->ready = 1;
    result = 0;
done:
    Py_XDECREF(ten);
    Py_XDECREF(magnitude);
    Py_XDECREF(power);
    Py_XDECREF(mantissa);
    Py_XDECREF(back);
    Py_XDECREF(amount);
    Py_XDECREF(one);
    Py_XDECREF(numerator);
    return result;
}

/* What the fast path found: the digits, or that CPython must decide (or an error). */
enum { DIGITS_OK = 0, DIGITS_UNDECIDED = 1, DIGITS_ERROR = -1 };

/* |x| * 10^-q exactly, if it is an integer below 2^64: x = m * 2^e, 1 <= m < 2^53, 1 <= q.
 * (The truncated mantissa of 10^-q puts such a product just below the integer.) */
static int
exact_quotient(uint64_t m, int e, int q, uint64_t *quotient)
{
    uint64_t five = 1;
    int i, shift = e - q; /* |x| * 10^-q = (m / 5^q) * 2^(e - q) */
    if (q > 22) /* 5^23 > 2^53 > m */
        return 0;
    for (i = 0; i < q; i++)
        five *= 5;
    if (m % five != 0)
        return 0;
    m /= five;
    if (shift >= 0) {
        if (shift >= 64 || m > (UINT64_MAX >> shift))
            return 0;
        *quotient = m << shift;
        return 1;
    }
    if (-shift >= 64 || (m & ((1ULL << -shift) - 1)) != 0)
        return 0;
    *quotient = m >> -shift;
    return 1;
}

/* The 17 significant digits of m * 2^e (1 <= m < 2^53) as the integer D, 10^16 <= D < 10^17,
 * and the decimal exponent *k of the leading digit. */
static int
seventeen_digits(uint64_t m, int e, uint64_t *digits, int *k)
{
    int zeros = m >> 52 ? 11 : leading_zeros_64(m);
    uint64_t n = m << zeros; /* 2^63 <= n < 2^64, x = n * 2^(e - zeros) */
    int binary = e - zeros + 63; /* 2^binary <= x < 2^(binary + 1) */
    int attempt, decimal = (int)floor(binary * 0.30102999566398120);
    for (attempt = 0; attempt < 3; attempt++) {
        int p = 16 - decimal, shift, t = 1, exact;
        Pow10 *c;
        uint64_t lo_hi, lo_lo, hi_hi, hi_lo, w0 = 0, w1 = 0, w2 = 0, integer = 0, fraction, half, up;
        if (p < POW10_MIN || p > POW10_MAX)
            return DIGITS_UNDECIDED;
        c = &pow10_cache[p - POW10_MIN];
        if (!c->ready && compute_pow10(p, c) < 0)
            return DIGITS_ERROR;
        exact = p < 0 && exact_quotient(m, e, -p, &integer);
        if (!exact) {
            /* n * c = w2 * 2^128 + w1 * 2^64 + w0 */
            multiply_64(n, c->lo, &lo_hi, &lo_lo);
            multiply_64(n, c->hi, &hi_hi, &hi_lo);
            w0 = lo_lo;
            w1 = lo_hi + hi_lo;
            w2 = hi_hi + (w1 < lo_hi);
            shift = -(e - zeros + c->exponent); /* x * 10^p = n * c / 2^shift */
            t = shift - 128;
            if (t < 1 || t > 63)
                return DIGITS_UNDECIDED;
            integer = w2 >> t;
        }
        if (integer >= TEN17) {
            decimal++;
            continue;
        }
        if (integer < TEN16) {
            decimal--;
            continue;
        }
        if (exact) {
            *digits = integer;
            *k = decimal;
            return DIGITS_OK;
        }
        /* The fraction's top word (t bits), then w1, w0; half is 2^(t-1) in that word. */
        fraction = w2 & ((1ULL << t) - 1);
        half = 1ULL << (t - 1);
        if (c->exact) {
            if (fraction != half)
                up = fraction > half;
            else if (w1 != 0 || w0 != 0)
                up = 1;
            else
                up = integer & 1; /* an exact tie: to even */
        }
        else {
            /* The true product is in (n * c, n * c + n): add n to see where its end lies. */
            uint64_t e0 = w0 + n, e1 = w1 + (e0 < w0), e2 = fraction + (e1 < w1);
            if (e2 >> t) /* the end reaches the next integer */
                return DIGITS_UNDECIDED;
            if (fraction >= half)
                up = 1; /* the true fraction is above one half */
            else if (e2 < half || (e2 == half && e1 == 0 && e0 == 0))
                up = 0; /* the whole interval is below one half */
            else
                return DIGITS_UNDECIDED;
        }
        integer += up;
        if (integer == TEN17) { /* 99999999999999999.5 and above: 1.0000000000000000e(k+1) */
            integer = TEN16;
            decimal++;
        }
        *digits = integer;
        *k = decimal;
        return DIGITS_OK;
    }
    return DIGITS_UNDECIDED;
}

/* Write "%.17g" % x at out: the number of characters (at most FIELD_MAX - 1), or -1 on error. */
static int
format_double(double x, char *out)
{
    uint64_t bits, m, digits;
    int e, k, n = 0, nd = 17, i, status, biased;
    char d[17];
    memcpy(&bits, &x, sizeof bits);
    biased = (int)((bits >> 52) & 0x7ff);
    m = bits & 0xfffffffffffffULL;
    if (biased == 0 && m == 0) { /* +-0 */
        if (bits >> 63)
            out[n++] = '-';
        out[n++] = '0';
        return n;
    }
    status = DIGITS_UNDECIDED;
    if (biased != 0x7ff) {
        if (biased == 0)
            e = -1074;
        else {
            m |= 1ULL << 52;
            e = biased - 1075;
        }
        status = seventeen_digits(m, e, &digits, &k);
    }
    if (status == DIGITS_ERROR)
        return -1;
    if (status == DIGITS_UNDECIDED) { /* inf, nan and the values the fast path cannot decide */
        char *text = PyOS_double_to_string(x, 'g', 17, 0, NULL);
        size_t length;
        if (text == NULL)
            return -1;
        length = strlen(text);
        if (length >= FIELD_MAX) { /* cannot happen for %.17g */
            PyMem_Free(text);
            PyErr_SetString(PyExc_SystemError, "csv_rows: unexpectedly long float text");
            return -1;
        }
        memcpy(out, text, length);
        PyMem_Free(text);
        return (int)length;
    }
    for (i = 16; i >= 0; i--) {
        d[i] = (char)('0' + digits % 10);
        digits /= 10;
    }
    while (d[nd - 1] == '0') /* d[0] is not 0 */
        nd--;
    if (bits >> 63)
        out[n++] = '-';
    if (k < -4 || k >= 17) { /* d.ddde+XX */
        int magnitude = k < 0 ? -k : k;
        out[n++] = d[0];
        if (nd > 1) {
            out[n++] = '.';
            memcpy(out + n, d + 1, (size_t)(nd - 1));
            n += nd - 1;
        }
        out[n++] = 'e';
        out[n++] = k < 0 ? '-' : '+';
        if (magnitude >= 100)
            out[n++] = (char)('0' + magnitude / 100);
        out[n++] = (char)('0' + magnitude / 10 % 10);
        out[n++] = (char)('0' + magnitude % 10);
    }
    else if (k < 0) { /* 0.000ddd */
        out[n++] = '0';
        out[n++] = '.';
        for (i = k + 1; i < 0; i++)
            out[n++] = '0';
        memcpy(out + n, d, (size_t)nd);
        n += nd;
    }
    else if (k + 1 >= nd) { /* an integer: ddd000 */
        memcpy(out + n, d, (size_t)nd);
        n += nd;
        for (i = nd; i < k + 1; i++)
            out[n++] = '0';
    }
    else { /* ddd.ddd */
        memcpy(out + n, d, (size_t)(k + 1));
        n += k + 1;
        out[n++] = '.';
        memcpy(out + n, d + k + 1, (size_t)(nd - k - 1));
        n += nd - k - 1;
    }
    return n;
}

static int
is_double_format(const char *format)
{
#if PY_LITTLE_ENDIAN
    const char *native = "<d";
#else
    const char *native = ">d";
#endif
    return format != NULL && (strcmp(format, "d") == 0 || strcmp(format, "@d") == 0 ||
                              strcmp(format, "=d") == 0 || strcmp(format, native) == 0);
}

static PyObject *
csv_rows(PyObject *module, PyObject *table)
{
    Py_buffer view;
    Py_ssize_t rows, columns, row, column, capacity;
    const double *values;
    char *text, *end;
    PyObject *result = NULL;
    (void)module;
    if (!PyObject_CheckBuffer(table)) {
        PyErr_Format(PyExc_TypeError, "csv_rows: expected a 2-D C-contiguous float64 array, got %.100s",
                     Py_TYPE(table)->tp_name);
        return NULL;
    }
    if (PyObject_GetBuffer(table, &view, PyBUF_RECORDS_RO) < 0)
        return NULL;
    if (!is_double_format(view.format) || view.itemsize != (Py_ssize_t)sizeof(double)) {
        PyErr_Format(PyExc_TypeError, "csv_rows: expected float64 values (buffer format 'd'), got format '%.20s'",
                     view.format == NULL ? "B" : view.format);
        goto done;
    }
    if (view.ndim != 2) {
        PyErr_Format(PyExc_ValueError, "csv_rows: expected a 2-D array (rows, columns), got %d dimensions",
                     view.ndim);
        goto done;
    }
    if (!PyBuffer_IsContiguous(&view, 'C')) {
        PyErr_SetString(PyExc_ValueError, "csv_rows: expected a C-contiguous array (numpy.ascontiguousarray)");
        goto done;
    }
    rows = view.shape[0];
    columns = view.shape[1];
    if (columns == 0 || rows == 0) { /* no values: an empty line per row */
        result = PyUnicode_New(columns == 0 ? rows : 0, 127);
        if (result != NULL)
            memset(PyUnicode_1BYTE_DATA(result), '\n', (size_t)(columns == 0 ? rows : 0));
        goto done;
    }
    if (columns > PY_SSIZE_T_MAX / FIELD_MAX / rows) {
        PyErr_NoMemory();
        goto done;
    }
    capacity = rows * columns * FIELD_MAX;
    text = PyMem_Malloc((size_t)capacity);
    if (text == NULL) {
        PyErr_NoMemory();
        goto done;
    }
    end = text;
    values = (const double *)view.buf;
    for (row = 0; row < rows; row++) {
        for (column = 0; column < columns; column++) {
            int n = format_double(values[row * columns + column], end);
            if (n < 0) {
                PyMem_Free(text);
                goto done;
            }
            end += n;
            *end++ = column + 1 < columns ? ',' : '\n';
        }
    }
    result = PyUnicode_New(end - text, 127);
    if (result != NULL)
        memcpy(PyUnicode_1BYTE_DATA(result), text, (size_t)(end - text));
    PyMem_Free(text);
done:
    PyBuffer_Release(&view);
    return result;
}

static PyMethodDef methods[] = {
    {"csv_rows", csv_rows, METH_O,
     "csv_rows($module, table, /)\n--\n\n"
     "The rows of a 2-D C-contiguous float64 table (any buffer of doubles) as CSV text: each value\n"
     "as '%.17g' % value, joined by ',', each row followed by '\\n'. TypeError if the table is not a\n"
     "buffer of doubles, ValueError if it is not 2-D or not C-contiguous."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module_definition = {
    PyModuleDef_HEAD_INIT,
    "orchestrator._float_text",
    "float64 tables as CSV text, byte-identical to Python's '%.17g' % value (see csv_rows).",
    -1,
    methods,
    NULL,
    NULL,
    NULL,
    NULL,
};

PyMODINIT_FUNC
PyInit__float_text(void)
{
    return PyModule_Create(&module_definition);
}
