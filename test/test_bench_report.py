"""bench/report_md.py rewrites BENCHMARKS.md from the results and keeps its hand-written end."""
from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / 'bench'))

import report_md  # noqa: E402


def test_a_rewrite_keeps_the_hand_written_sections(tmp_path, monkeypatch) -> None:
    out = tmp_path / 'BENCHMARKS.md'
    tail = f'{report_md.HAND_WRITTEN} kept.\n\n## By hand\n\nA figure: 0.42 m.\n'
    out.write_text('# Benchmarks\n\n## Old generated part\n\nstale\n\n---\n\n' + tail)
    monkeypatch.setattr(report_md, 'OUT', out)
    monkeypatch.setattr(report_md, '_load', lambda name: None)     # no results at all
    report_md.write()
    text = out.read_text()
    assert 'stale' not in text
    assert text.count('Not measured yet in this checkout.') == len(report_md.SECTIONS)
    assert text.endswith('\n---\n\n' + tail)
    report_md.write()                       # a second rewrite changes nothing
    assert out.read_text() == text


def test_the_real_file_has_the_marker() -> None:
    assert report_md.HAND_WRITTEN in (ROOT / 'BENCHMARKS.md').read_text()
