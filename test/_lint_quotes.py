"""A flake8 plugin (setup.cfg, ``[flake8:local-plugins]``): one quote style.

Q000: a string in double quotes that could be in single ones (it holds no single quote).
Q001: a triple-quoted string in single quotes (docstrings and long text use triple double).
flake8-quotes would do this, but it is not on the package index this project installs
from; the rule is ament's (inline quotes single, multiline quotes triple double).
"""
from __future__ import annotations

import tokenize
from typing import Iterator


def body(text: str) -> str:
    """A string token without its prefix (``r``, ``b``, ``f`` ...)."""
    return text.lstrip('rRbBfFuU')


class QuoteChecker:
    name = 'formation-quotes'
    version = '1.0'

    def __init__(self, tree, file_tokens) -> None:
        self.tokens = file_tokens

    def run(self) -> Iterator[tuple[int, int, str, type]]:
        for tok in self.tokens:
            if tok.type != tokenize.STRING:
                continue
            s = body(tok.string)
            if s.startswith("'''"):
                yield (*tok.start, "Q001 triple single quotes: use '\"\"\"'", type(self))
            elif s.startswith('"') and not s.startswith('"""') and "'" not in s[1:-1]:
                yield (*tok.start, 'Q000 double quotes where single ones do', type(self))
