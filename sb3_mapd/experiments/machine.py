"""The machine a run was made on, as far as its floats depend on it.

A seeded run's floats depend on the machine as well as on the code and the seed: MKL picks its matrix kernels by CPU, so
the same code and seed train other floats on another CPU model (on an AMD EPYC none of the 20 training fingerprints
that the same training code gives on an Intel Xeon were equal). Records and fingerprint files keep this description
beside the commit.

The module imports only the standard library, numpy and torch, so that a benchmark can load it by path while it runs
against an older checkout of the package.
"""

from __future__ import annotations

import platform
from pathlib import Path

import numpy as np
import torch as th


def machine_description() -> dict[str, str]:
    """:return: ``cpu`` (the model name from ``/proc/cpuinfo``, else ``platform.processor()``), ``cpu_capability`` (the
    instruction set of torch's own kernels), and the ``torch`` and ``numpy`` versions."""
    cpu = platform.processor()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    capability = th.backends.cpu.get_cpu_capability()
    return {"cpu": cpu, "cpu_capability": capability, "torch": th.__version__, "numpy": np.__version__}
