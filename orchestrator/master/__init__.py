"""The master: runs connected FMU instances with a coupling algorithm.

``components`` (FMU instances on FMPy), ``variable_types`` (FMI value types), ``exchange``
(what passes between components), ``extrapolation``, ``algorithms`` (Jacobi, Gauss-Seidel,
iteration), ``adaptive`` (the adaptive macro step), ``balance`` (conserved quantities),
``execution`` (the run loop), ``interrupt`` (clean Ctrl-C).
"""
