"""flake8 over the package and its tests, as ros2/examples does (ament_flake8).

The configuration is setup.cfg's [flake8] section (what the code passes today); see there.
"""
from pathlib import Path

from ament_flake8.main import main_with_errors
import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.flake8
@pytest.mark.linter
def test_flake8():
    rc, errors = main_with_errors(argv=[
        '--config', str(ROOT / 'setup.cfg'),
        str(ROOT / 'formation_ros'), str(ROOT / 'test'), str(ROOT / 'setup.py')])
    assert rc == 0, \
        'Found %d code style errors / warnings:\n' % len(errors) + \
        '\n'.join(errors)
