"""The README opens with the two set-up commands, and .ci/run runs the second one."""
from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
SETUP = 'python3 -m venv .venv && .venv/bin/pip install -q -r requirements.txt -e .'


def setup_commands() -> list[str]:
    text = (REPO / 'README.md').read_text()
    title, rest = text.split('\n', 1)
    assert title.startswith('# ')
    block = re.match(r'\s*```\n(.*?)\n```', rest, re.S)
    assert block, 'README must open with a code block right after the title'
    return block.group(1).splitlines()


def test_readme_opens_with_the_two_setup_commands() -> None:
    assert setup_commands() == [f'{SETUP} && .venv/bin/convoy --duration 60',
                                f'{SETUP} && .venv/bin/python -m pytest']


def test_ci_runs_the_readme_test_command() -> None:
    ci = [line.strip() for line in (REPO / '.ci' / 'run').read_text().splitlines()]
    install, test = setup_commands()[1].split(' && ')[1:]
    assert install in ci
    assert f'{test} || status=$?' in ci
    assert 'set -euo pipefail' in ci


@pytest.mark.parametrize('pytest_exit, ci_exit', [(0, 0), (1, 1), (2, 2), (5, 1)])
def test_ci_exit_codes(tmp_path: Path, pytest_exit: int, ci_exit: int) -> None:
    """Run .ci/run against a stand-in .venv whose pytest exits with `pytest_exit`."""
    (tmp_path / '.ci').mkdir()
    shutil.copy(REPO / '.ci' / 'run', tmp_path / '.ci' / 'run')
    bin_dir = tmp_path / '.venv' / 'bin'
    bin_dir.mkdir(parents=True)
    for name, code in (('pip', 0), ('python', pytest_exit)):
        (bin_dir / name).write_text(f'#!/bin/sh\necho "{name} $*" >> "$0.calls"\nexit {code}\n')
        (bin_dir / name).chmod(0o755)
    done = subprocess.run(['bash', '.ci/run'], cwd=tmp_path, capture_output=True, text=True,
                          stdin=subprocess.DEVNULL)
    assert done.returncode == ci_exit, done.stderr
    assert (bin_dir / 'python.calls').read_text() == 'python -m pytest\n'
    assert (bin_dir / 'pip.calls').read_text() == 'pip install -q -r requirements.txt -e .\n'
    assert ('no tests' in done.stderr) == (pytest_exit == 5)
