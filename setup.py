"""Builds the optional C pieces (common/native.py); everything else is in pyproject.toml.

- plant/_rk4.c: the plant's RK4 step, rotors and floor;
- fc/_control.c: the fc's controller law and thrust-priority mixer;
- common/_framing.c: MAVLink 2 framing and the scan of datagrams (common/fastmav.py).

`optional=True`: without a compiler the install still succeeds and the Python runs, which gives the same
numbers (the C keeps Python's order of operations; FMA contraction and builtin math are off).
"""

from setuptools import Extension, setup

FLAGS = ["-O2", "-ffp-contract=off", "-fno-fast-math", "-fno-builtin"]

setup(
    ext_modules=[
        Extension("quadsitl.plant._rk4", sources=["plant/_rk4.c"], extra_compile_args=FLAGS, optional=True),
        Extension("quadsitl.fc._control", sources=["fc/_control.c"], extra_compile_args=FLAGS, optional=True),
        Extension("quadsitl.common._framing", sources=["common/_framing.c"], extra_compile_args=FLAGS, optional=True),
    ]
)
