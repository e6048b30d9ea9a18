"""FMU sources of the project and the plain-numpy physics they share.

``fmus.physics`` holds every equation (no FMI); the three scripts beside it are thin
pythonfmu wrappers; ``fmus.build`` packs them into ``build/fmus/*.fmu``.
"""
