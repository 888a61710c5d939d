"""Test configuration: float64 JAX and a fast, reproducible Hypothesis profile.

x64 is switched on at import, before any test module builds an array, so every
test may ask for float64 explicitly (``make_params(..., dtype=np.float64)``);
code that does not pass a dtype still gets its own default.
"""

from __future__ import annotations

import jax
from hypothesis import HealthCheck, settings

jax.config.update("jax_enable_x64", True)

# JAX's own test profile: derandomized (same examples every run), no deadline (the
# first example of a test pays for compilation); few examples keep the suite fast.
settings.register_profile(
    "deltasort",
    derandomize=True,
    deadline=None,
    max_examples=12,
    print_blob=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
settings.load_profile("deltasort")
