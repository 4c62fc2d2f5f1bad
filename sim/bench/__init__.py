"""The timing benchmark of ``ltv-mpc bench`` and its baselines (IPOPT, qpmpc).

Installed with the package, so ``ltv-mpc bench`` works from a wheel; the developer-only
tuning scripts stay in the repository's ``benchmarks/`` folder, which is not installed.
"""
