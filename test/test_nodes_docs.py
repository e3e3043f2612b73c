"""docs/nodes.md's parameter tables are the nodes' own parameter specs.

``python test/test_nodes_docs.py`` rewrites the tables from the code.
"""
from __future__ import annotations

import re
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
DOC = REPO / 'docs' / 'nodes.md'
sys.path.insert(0, str(REPO))

from formation_ros.core.robot import KHEPERA_III  # noqa: E402
from formation_ros.nodes.params import param_table  # noqa: E402
from formation_ros.nodes.robot.config import control_params, robot_params  # noqa: E402
from formation_ros.nodes.trajectory import trajectory_params  # noqa: E402


def tables() -> dict[str, str]:
    return {
        'robot parameters': param_table(robot_params('follower')
                                        + control_params(KHEPERA_III)),
        'trajectory parameters': param_table(trajectory_params()),
    }


def render(text: str) -> str:
    for key, table in tables().items():
        pat = re.compile(rf'(<!-- BEGIN {key} -->\n).*?(<!-- END {key} -->)', re.S)
        assert pat.search(text), key
        text = pat.sub(lambda m: m.group(1) + table + m.group(2), text)
    return text


def test_parameter_tables_match_the_code():
    text = DOC.read_text()
    assert render(text) == text, 'docs/nodes.md is stale: run python test/test_nodes_docs.py'


if __name__ == '__main__':
    DOC.write_text(render(DOC.read_text()))
    print(f'wrote {DOC}')
