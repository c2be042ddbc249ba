"""The optional compiled modules, each built when a C compiler is there, else skipped (the install still works
and the pure-Python reference runs):

* sim_vehicle/_cstep.c: the simulator's physics step (the simulator steps in pure Python without it);
* gateway/mavlink/_dataplane.c: the router's data plane for a UDP vehicle link (Linux only; without it the
  pure-Python router runs, see gateway.mavlink.dataplane and ALTGUARD_DATAPLANE);
* gateway/safety/_ckernel.c: the safety filter's hot kernels (the command window's sweep and the filter's
  ceiling-only closed form; without it the pure-Python reference runs, see gateway.safety.prediction.PRIOR_IMPL).

ALTGUARD_PURE=1 builds none (a pure py3-none-any wheel). Everything else is in pyproject.toml."""

import os
import sys

from setuptools import Extension, setup

# No fast-math and no floating-point contraction (fused multiply-add): the compiled step must give the
# same bits as the Python one (sim_vehicle.model).
FLAGS = [] if sys.platform == "win32" else ["-O2", "-fno-fast-math", "-ffp-contract=off"]

setup(ext_modules=[] if os.environ.get("ALTGUARD_PURE") == "1" else [
    Extension("sim_vehicle._cstep", ["sim_vehicle/_cstep.c"], extra_compile_args=FLAGS, optional=True),
    Extension("gateway.mavlink._dataplane", ["gateway/mavlink/_dataplane.c"], extra_compile_args=FLAGS,
              optional=True),
    Extension("gateway.safety._ckernel", ["gateway/safety/_ckernel.c"], extra_compile_args=FLAGS, optional=True),
])
