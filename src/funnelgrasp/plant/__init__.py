"""The finger: parameters, dynamics, kinematics, objects, contact, sensors."""

from funnelgrasp.plant.model import FingerModel
from funnelgrasp.plant.objects import DiskObject, Disturbance, pack_plant_params
from funnelgrasp.plant.params import FingerParams
from funnelgrasp.plant.sensors import (
    CompositeNoise,
    ForceSensor,
    GaussianNoise,
    MeasurementNoise,
    QuantisationNoise,
    SinusoidalNoise,
)
from funnelgrasp.plant.system import (
    ContactState,
    FingerPlant,
    contact_state,
    pack_plants,
)

__all__ = [
    "CompositeNoise",
    "ContactState",
    "DiskObject",
    "Disturbance",
    "FingerModel",
    "FingerParams",
    "FingerPlant",
    "ForceSensor",
    "GaussianNoise",
    "MeasurementNoise",
    "QuantisationNoise",
    "SinusoidalNoise",
    "contact_state",
    "pack_plant_params",
    "pack_plants",
]
