"""Run every benchmark, then write BENCHMARKS.md from the results (one command).

    .venv/bin/python bench/run_all.py            # all
    .venv/bin/python bench/run_all.py tick offline   # some

Each benchmark also stores its figures in bench/results/<name>.json; BENCHMARKS.md is
regenerated from whatever results exist, so figures and text never disagree.
"""
from __future__ import annotations

import importlib
import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))

ALL = ["tick", "offline", "latency", "fast", "scale", "soak"]


def main(argv: list[str]) -> int:
    names = argv or ALL
    for name in names:
        mod = f"bench_{name}"
        if not (HERE / f"{mod}.py").exists():
            print(f"(no benchmark {mod}.py)")
            continue
        print(f"\n### {name}")
        fn = importlib.import_module(mod).main
        # the benchmarks with options of their own parse argv: give them none (else they
        # would read run_all's own arguments)
        if fn.__code__.co_argcount:
            fn([])
        else:
            fn()
    from report_md import write
    path = write()
    print(f"\nwrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
