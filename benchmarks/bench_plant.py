"""Plant-kernel speed against solve_ivp: ``python benchmarks/bench_plant.py [--quick] [--out DIR]``.

The same measurement as ``funnelgrasp bench --what plant``; figures are ratios
against a per-sample ``solve_ivp`` loop timed in the same process.
"""

import sys

from funnelgrasp.cli import main

sys.exit(main(["bench", "--what", "plant", *sys.argv[1:]]))
