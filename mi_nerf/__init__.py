"""mi-nerf: neural radiance fields as a Mitsuba 3 integrator, trained with Dr.Jit AD.

Importing the package selects a Mitsuba variant (``MI_NERF_VARIANT``, else the variant
already set, else ``llvm_ad_rgb``) and registers the ``nerf`` integrator for it.
"""
from .plugins.variant import use_variant

__version__ = "0.1.0"

use_variant()
