"""Plant-kernel speed (issue 2, point 8): ``python benchmarks/bench_plant.py [--quick]``.

The same measurement as ``funnelgrasp bench``; figures are ratios against a
per-sample ``solve_ivp`` loop timed in the same process.
"""

import argparse
import json
from pathlib import Path

from funnelgrasp.experiments.bench import format_report, run_plant_benchmark

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--quick", action="store_true", help="short smoke run")
parser.add_argument("--out", default="results/bench", help="output folder")
args = parser.parse_args()

report = run_plant_benchmark(quick=args.quick)
Path(args.out).mkdir(parents=True, exist_ok=True)
(Path(args.out) / "bench.json").write_text(json.dumps(report, indent=2))
print(format_report(report))
