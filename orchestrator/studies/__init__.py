"""Studies built on the master: sweeps of the macro step, their reports and the paper's figures.

``study`` (the sweep), ``report`` (its tables and plots), ``paper`` (the paper's figures),
``future_work`` (the paper's future-work motions), ``derivatives`` (output-derivative against
history extrapolation, measured), ``runners`` (where a sweep's tasks run), ``styles`` (how every
plotted series looks).
"""
