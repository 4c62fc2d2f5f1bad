"""Vehicle models: continuous-time dynamics, analytic Jacobians, steady-state maps."""

from ltv_mpc.models.base import Model, NormConstraint
from ltv_mpc.models.boat import Boat
from ltv_mpc.models.quadcopter import Quadcopter
from ltv_mpc.models.registry import VEHICLES, register_vehicle, vehicle_class

__all__ = ["VEHICLES", "Boat", "Model", "NormConstraint", "Quadcopter", "register_vehicle",
           "vehicle_class"]
