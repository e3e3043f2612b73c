"""split against robot_host at one size, interleaved, so that both see the same load.

    .venv/bin/python bench/scale_pair.py N ROUNDS

Each round runs ``bench_scale.run_once('split', N)`` then ``run_once('robot_host', N)``
(20 s of motion each) and prints their figures.
"""
from __future__ import annotations

import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))

import bench_scale  # noqa: E402

from formation_ros.convoy.domains import reserve  # noqa: E402


def main(argv: list[str]) -> int:
    n, rounds = int(argv[0]), int(argv[1])
    lease = reserve()                 # held until exit
    work = Path(tempfile.mkdtemp(prefix="scale-pair-"))
    for _ in range(rounds):
        for mode in ("split", "robot_host"):
            bench_scale.run_once(mode, n, 20.0, work, lease.domain)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
