"""The timing benchmark of the LTV-MPC and its baselines (IPOPT through CasADi, qpmpc)."""
