"""Test-suite settings: one torch thread (small networks run fastest on one CPU thread, and tests run side by side)."""

import matplotlib
import torch as th

matplotlib.use("Agg")
th.set_num_threads(1)
