"""What is run: system descriptions, their SSP files, validation, the built FMUs.

``system`` (components, connections, the built-in systems), ``ssp`` (reading and packing
.ssp files), ``validate`` (checks before a run), ``fmu_store`` (where the built FMUs live).
"""
