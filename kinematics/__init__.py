"""The pure maths of augur: the model, the chain, the propagation methods, their kernels."""

from kinematics import jit_cache as _jit_cache

_jit_cache.configure()  # before any kernel module imports numba
