"""Env speed against Acrobot-v1: ``python benchmarks/bench_env.py [--quick] [--out DIR]``.

Single-env steps per second through ``gym.make`` as a ratio to ``Acrobot-v1``
timed in the same process, and the native vector env at 1024 envs. The same
measurement as ``funnelgrasp bench --what env``.
"""

import sys

from funnelgrasp.cli import main

sys.exit(main(["bench", "--what", "env", *sys.argv[1:]]))
