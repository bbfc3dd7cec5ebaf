"""Scenario generators: sensing graphs (path, ring, star, grid, complete, random geometric,
Erdős–Rényi) with weights that satisfy the gain condition, and seeded random initial conditions.

``[graph] generator = ...`` and ``[initial_conditions]`` in a scenario file are expanded by
:func:`rdv_mav.scenarios.generate.expand` (docs/config.md, "Generated scenarios").
"""
