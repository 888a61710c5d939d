"""deltasort_jax: a JAX-vectorized batch experiment engine for Delta-robot conveyor
pick-and-place sorting, after Zhang et al. (2018), "Simultaneous path planning and
trajectory optimization for high-speed sorting system".

Importing the package does not initialise any JAX backend (so the CLI can still
choose the number of host devices).
"""

from .engine.policies import POLICIES, Policy, StepView, get_policy, register_policy
from .model.scene import ORDERS, Params, Scene, load_scene, make_params

__version__ = "0.1.0"
__all__ = ["ORDERS", "POLICIES", "Params", "Policy", "Scene", "StepView", "get_policy", "load_scene",
           "make_params", "register_policy", "__version__"]
