"""The C extension modules: orchestrator._float_text (orchestrator/float_text.c: float64 tables as
CSV text, identical to Python's "%.17g") and orchestrator.master._step_loop
(orchestrator/master/step_loop.c: the master's fixed-step loop over FMI 2.0 and 3.0 calls); everything
else about the package is in pyproject.toml."""

from setuptools import Extension, setup

FLAGS = ["-std=c99", "-Wall", "-Wextra", "-ffp-contract=off"]  # no fused multiply-add: as Python's arithmetic

setup(ext_modules=[Extension("orchestrator._float_text", ["orchestrator/float_text.c"], extra_compile_args=FLAGS),
                   Extension("orchestrator.master._step_loop", ["orchestrator/master/step_loop.c"],
                             extra_compile_args=FLAGS)])
