"""Every relative link in the README, BENCHMARKS.md, docs/ and the sample bags' READMEs resolves.

A link to a file must name one that exists; a link with an anchor (``file.md#section`` or
``#section``) must name a heading of that file, slugged as GitHub does.
"""
from __future__ import annotations

from pathlib import Path
import re

import pytest

REPO = Path(__file__).resolve().parent.parent
DOCS = sorted([REPO / 'README.md', REPO / 'BENCHMARKS.md', *(REPO / 'docs').glob('*.md'),
               *(REPO / 'bags').glob('*/README.md')])
LINK = re.compile(r'!?\[(?:[^\]\[]|\[[^\]]*\])*\]\(([^)\s]+)(?:\s+"[^"]*")?\)')
FENCE = re.compile(r'^```.*?^```', re.S | re.M)
INLINE_CODE = re.compile(r'`[^`\n]*`')


def prose(text: str) -> str:
    """``text`` without fenced code blocks (links there are not links)."""
    return FENCE.sub('', text)


def slug(heading: str) -> str:
    """Anchor of a heading as GitHub makes it: link text kept, lower case, no punctuation, '-' for spaces."""
    text = re.sub(r'\[([^\]]*)\]\([^)]*\)', r'\1', heading).strip().lower()
    text = re.sub(r'[^\w\- ]', '', text)
    return text.replace(' ', '-')


def anchors(path: Path) -> set[str]:
    seen: dict[str, int] = {}
    out = set()
    for line in prose(path.read_text()).splitlines():
        m = re.match(r'#{1,6}\s+(.*?)\s*#*\s*$', line)
        if not m:
            continue
        base = slug(m.group(1))
        n = seen.get(base, 0)
        seen[base] = n + 1
        out.add(base if n == 0 else f'{base}-{n}')
    return out


def links(path: Path) -> list[str]:
    text = INLINE_CODE.sub('', prose(path.read_text()))
    return [m.group(1) for m in LINK.finditer(text)]


def broken(path: Path) -> list[str]:
    bad = []
    for target in links(path):
        if re.match(r'[a-z][a-z0-9+.-]*:', target):   # http:, https:, mailto:
            continue
        file_part, _, anchor = target.partition('#')
        dest = (path.parent / file_part).resolve() if file_part else path
        if not dest.exists():
            bad.append(f'{target}: no such file')
        elif anchor and dest.suffix == '.md' and anchor not in anchors(dest):
            bad.append(f'{target}: no heading #{anchor} in {dest.name}')
    return bad


def test_the_checker_sees_links_anchors_and_breakage(tmp_path: Path) -> None:
    (tmp_path / 'a.md').write_text(
        '# Title\n\n## The `--lab` run (offline)\n\n## Dup\n\n## Dup\n\n'
        'See [b](b.md#the-heading), [x](#the---lab-run-offline), [d](#dup-1), '
        '![img](missing.png), [web](https://example.org/x), `[not](a link)`.\n\n'
        '```\n[in code](nowhere.md)\n```\n')
    (tmp_path / 'b.md').write_text('# The heading\n')
    assert links(tmp_path / 'a.md') == ['b.md#the-heading', '#the---lab-run-offline', '#dup-1',
                                        'missing.png', 'https://example.org/x']
    assert broken(tmp_path / 'a.md') == ['missing.png: no such file']
    (tmp_path / 'b.md').write_text('# Another heading\n')
    assert broken(tmp_path / 'a.md') == ['b.md#the-heading: no heading #the-heading in b.md',
                                         'missing.png: no such file']


@pytest.mark.parametrize('doc', DOCS, ids=lambda p: str(p.relative_to(REPO)))
def test_every_relative_link_resolves(doc: Path) -> None:
    assert broken(doc) == [], f'{doc.relative_to(REPO)}: broken links'
