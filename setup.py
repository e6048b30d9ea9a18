"""The C extension module orchestrator._float_text (orchestrator/float_text.c: float64 tables as
CSV text, identical to Python's "%.17g"); everything else about the package is in pyproject.toml."""

from setuptools import Extension, setup

setup(ext_modules=[Extension("orchestrator._float_text", ["orchestrator/float_text.c"],
                             extra_compile_args=["-std=c99", "-Wall", "-Wextra"])])
