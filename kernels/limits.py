"""Compile-time limits shared by the kernels and the config validation (no Taichi import)."""

#: Largest interaction capacity N_u the neighbour kernels can hold per agent.
#: The bounded-k insertion sort keeps this many candidates in registers.
MAX_INTERACTION_CAPACITY = 16
