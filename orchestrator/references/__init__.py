"""What a co-simulation is compared with.

``models`` (the monolithic reference models), ``names`` (their registry, without scipy),
``builtin_match`` (which model a system is), ``self_reference`` and ``tabulated`` (the
co-simulation's own limit, a CSV table), ``choice`` (the rules picking a reference),
``for_run`` (a single run's reference), ``compare`` (errors and convergence orders).
"""
