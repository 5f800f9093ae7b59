"""Numba set-up (`jit.kernel`) and the numerics both sites share (`signals`, `flnn`)."""
