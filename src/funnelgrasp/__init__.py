"""funnelgrasp: funnel-based control of an under-actuated compliant finger."""

from funnelgrasp.plant import FingerModel, FingerParams, FingerPlant

__version__ = "0.1.0"

__all__ = ["FingerModel", "FingerParams", "FingerPlant", "__version__"]
