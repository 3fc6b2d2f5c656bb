"""Builds the optional C RK4 step of the plant (plant/_rk4.c); everything else is in pyproject.toml.

`optional=True`: without a compiler the install still succeeds and the plant runs its Python step,
which gives the same numbers (the C code keeps Python's order of operations, and FMA contraction is off).
"""

from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(
            "quadsitl.plant._rk4",
            sources=["plant/_rk4.c"],
            extra_compile_args=["-O2", "-ffp-contract=off", "-fno-fast-math"],
            optional=True,
        )
    ]
)
