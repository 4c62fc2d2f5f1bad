"""Vehicle models: continuous-time dynamics, analytic Jacobians, steady-state maps."""

from ltv_mpc.models.base import Model, NormConstraint
from ltv_mpc.models.boat import Boat
from ltv_mpc.models.quadcopter import Quadcopter

__all__ = ["Boat", "Model", "NormConstraint", "Quadcopter"]
