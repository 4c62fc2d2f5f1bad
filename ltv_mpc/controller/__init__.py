"""One agent's MPC (layer 3): :class:`MPC`, its options, its :class:`Plan`, the terminal modes.

``mpc`` holds the controller and its step (linearize -> assemble -> terminal -> backend ->
plan), ``terminal`` the four ways of writing the terminal constraint, ``coldstart`` the conic
cold start, ``plan`` the results and the paper's cost, ``options`` :class:`MPCOptions`.
"""

from ltv_mpc.controller.mpc import MPC
from ltv_mpc.controller.options import TERMINAL_MODES, MPCOptions
from ltv_mpc.controller.plan import Plan, TerminalReport, paper_cost
from ltv_mpc.controller.terminal import (
    CuttingPlanes,
    ExactCone,
    InnerPolytope,
    NoTerminal,
    Terminal,
)

__all__ = ["MPC", "TERMINAL_MODES", "CuttingPlanes", "ExactCone", "InnerPolytope",
           "MPCOptions", "NoTerminal", "Plan", "Terminal", "TerminalReport", "paper_cost"]
