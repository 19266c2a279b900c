"""The pure swarm core: numpy and numba-compiled kernels, no I/O.

Shared by the offline Monte-Carlo engine and the live twin server. Arrays carry explicit
axes (runs, agents[, 2]); the live path passes runs = 1.
"""
