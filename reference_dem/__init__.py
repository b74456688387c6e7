"""crossdem's reference engine: the Cundall & Strack (1979) disc model of the paper, in 2D.

Modules, from the ground up: ``errors``, ``effects`` (what a case may list), ``case`` (loader),
``packing`` (seeded placement), ``timestep`` (critical-step guard), ``neighbours`` (Verlet and
cell lists), ``assemble`` (the step, generated from the listed effects), ``engine`` (state,
stages, energy account), ``results`` (the common result format).
"""
__version__ = "0.1.0"
