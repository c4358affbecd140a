"""Env speed (issue 3, point 10): ``python benchmarks/bench_env.py [--quick]``.

Single-env steps per second through ``gym.make`` as a ratio to ``Acrobot-v1``
timed in the same process, and the native vector env at 1024 envs. The same
measurement as ``funnelgrasp bench --what env``.
"""

import argparse
import json
from pathlib import Path

from funnelgrasp.experiments.bench import format_env_report, run_env_benchmark

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--quick", action="store_true", help="short smoke run")
parser.add_argument("--out", default="results/bench", help="output folder")
args = parser.parse_args()

report = run_env_benchmark(quick=args.quick)
Path(args.out).mkdir(parents=True, exist_ok=True)
(Path(args.out) / "bench_env.json").write_text(json.dumps(report, indent=2))
print(format_env_report(report))
