"""Run every benchmark in this folder (bench_*.py), one after another: python benchmarks/run_all.py"""

import runpy
import sys
from pathlib import Path

here = Path(__file__).parent
for path in sorted(here.glob("bench_*.py")):
    print(f"\n## {path.name}")
    sys.argv = [str(path)] + sys.argv[1:]
    try:
        runpy.run_path(str(path), run_name="__main__")
    except SystemExit:
        pass
