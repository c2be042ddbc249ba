"""The optional compiled physics step (sim_vehicle/_cstep.c): built when a C compiler is there, else skipped
(the install still works and the simulator steps in pure Python). ALTGUARD_PURE=1 leaves it out (a pure
py3-none-any wheel, e.g. for a companion computer: the gateway never uses it). Everything else is in
pyproject.toml."""

import os
import sys

from setuptools import Extension, setup

# No fast-math and no floating-point contraction (fused multiply-add): the compiled step must give the
# same bits as the Python one (sim_vehicle.model).
FLAGS = [] if sys.platform == "win32" else ["-O2", "-fno-fast-math", "-ffp-contract=off"]

setup(ext_modules=[] if os.environ.get("ALTGUARD_PURE") == "1" else
      [Extension("sim_vehicle._cstep", ["sim_vehicle/_cstep.c"], extra_compile_args=FLAGS, optional=True)])
