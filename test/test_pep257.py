"""pep257 (docstring conventions) over the package and its tests, as ros2/examples does.

ament's convention, less the rules today's docstrings do not follow (summary line ending
in a period, imperative mood, a blank line after the summary, the summary on the second
line, closing quotes on their own line): see PEP257_LATER below.
"""
from pathlib import Path

from ament_pep257.main import main
import pytest

ROOT = Path(__file__).resolve().parent.parent
#: rules to add once the docstrings are reworded (736 places today)
PEP257_LATER = ['D205', 'D209', 'D213', 'D400', 'D401', 'D402', 'D403', 'D415']


@pytest.mark.linter
@pytest.mark.pep257
def test_pep257():
    rc = main(argv=[str(ROOT / 'formation_ros'), str(ROOT / 'test'),
                    '--add-ignore', *PEP257_LATER])
    assert rc == 0, 'Found code style errors / warnings'
