"""Co-simulation master for FMI 2.0 and 3.0 CS FMUs on FMPy's FMU API, with monolithic references."""

import os

# One BLAS thread for the FMUs' small matrices, before numpy loads OpenBLAS (the reason and the
# measurement: fmus/physics/__init__.py, which the FMUs carry; the environment's value wins).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
