"""Builds the optional C pieces (common/native.py); everything else is in pyproject.toml.

- plant/_rk4.c: the plant's RK4 step, rotors and floor;
- plant/_sensing.c: the plant's IMU and odometry measurements;
- plant/_wire.c: the plant's ground-truth message (HIL_STATE_QUATERNION's payload);
- fc/_control.c: the fc's controller law, thrust-priority mixer and battery drain;
- fc/_estimation.c: the estimator's attitude step and propagation per IMU sample, the pose fusion's walks over
  the stored steps (and a pose's comparison and whole correction), and the rate observer;
- common/_framing.c: MAVLink 2 framing, the scan of datagrams and the decoding of the reader's types (common/fastmav.py).

`optional=True`: without a compiler the install still succeeds and the Python runs, which gives the same
numbers (the C keeps Python's order of operations; FMA contraction and builtin math are off). What the
pieces share is common/_native.h (MANIFEST.in carries it into a source distribution).
"""

from setuptools import Extension, setup

FLAGS = ["-O2", "-ffp-contract=off", "-fno-fast-math", "-fno-builtin"]
BUILD = dict(extra_compile_args=FLAGS, include_dirs=["common"], depends=["common/_native.h"], optional=True)

setup(
    ext_modules=[
        Extension("quadsitl.plant._rk4", sources=["plant/_rk4.c"], **BUILD),
        Extension("quadsitl.plant._sensing", sources=["plant/_sensing.c"], **BUILD),
        Extension("quadsitl.plant._wire", sources=["plant/_wire.c"], **BUILD),
        Extension("quadsitl.fc._control", sources=["fc/_control.c"], **BUILD),
        Extension("quadsitl.fc._estimation", sources=["fc/_estimation.c"], **BUILD),
        Extension("quadsitl.common._framing", sources=["common/_framing.c"], **BUILD),
    ]
)
