"""Co-simulation master for FMI 2.0 CS FMUs on FMPy's FMU API, with monolithic references."""
