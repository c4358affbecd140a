"""Closed-loop speed of the analysed batched loops: ``python benchmarks/bench_closed_loop.py [--quick] [--out DIR]``.

The analysed batched closed loops (plant + controller + observer: Theorem 1's
GAC loop and the stabilization loop) in sample-steps per second at 100 kHz, and
as a ratio to a per-sample ``solve_ivp`` loop on the same closed loop timed in
the same process. The same measurement as ``funnelgrasp bench --what closed-loop``.
"""

import sys

from funnelgrasp.cli import main

sys.exit(main(["bench", "--what", "closed-loop", *sys.argv[1:]]))
