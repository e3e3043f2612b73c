"""``report``: the paper's RMS table, figures and a CSV from a bag (:mod:`.cli`)."""

from .cli import main, report  # noqa: F401
