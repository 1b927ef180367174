"""``python -m bench [NAME …]``: run the benchmarks (modules bench/bench_NAME.py with a main())."""

import importlib
import pkgutil
import sys
from pathlib import Path

BENCH_DIR = str(Path(__file__).parent)
names = sys.argv[1:] or sorted(m.name[len("bench_"):] for m in pkgutil.iter_modules([BENCH_DIR])
                               if m.name.startswith("bench_"))
for name in names:
    print(f"== bench {name}", flush=True)
    importlib.import_module(f"bench.bench_{name}").main()
