"""The one error type the bag tools raise for bad input."""

from __future__ import annotations


class BagError(Exception):
    """A bag cannot be opened, read or written as asked.

    The message is always one line that names the problem (and, for a missing
    topic, lists the topics the bag has), so a command can print it as is.
    """

    def __init__(self, message: str) -> None:
        super().__init__(' '.join(str(message).split()))


def reason(err: BaseException) -> str:
    """An exception as one short line, for a BagError's message."""
    text = ' '.join(str(err).split()) or type(err).__name__
    return text if len(text) < 300 else text[:297] + '...'
