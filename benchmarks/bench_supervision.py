"""Supervised episodes against Acrobot-v1: ``python benchmarks/bench_supervision.py [--quick] [--out DIR]``.

Env-steps per second of full-task episodes under the funnel supervisor and
the event switcher, 256 episodes batched, and of the supervisor one episode
at a time, each as a ratio to ``Acrobot-v1`` timed in turn in the same
process. The same measurement as ``funnelgrasp bench --what supervision``.
"""

import sys

from funnelgrasp.cli import main

sys.exit(main(["bench", "--what", "supervision", *sys.argv[1:]]))
