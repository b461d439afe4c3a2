"""Sources of the two MK robot FMUs: model math (:mod:`mk_model`) and the pythonfmu classes.

``build_fmu.py`` bundles this package into each FMU under a name of its own.
"""
