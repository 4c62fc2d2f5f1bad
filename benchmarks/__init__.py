"""Developer-only scripts (tuning, core-loop timing); not installed.

The benchmark is :mod:`sim.bench`.
"""
