"""Progress lines of long runs (benchmarks, tuning): the ``metacal`` logger, on stderr when the
command line set it up (``-q`` silences them). Results go to stdout."""

from __future__ import annotations

import logging

LOGGER = logging.getLogger("metacal")


def progress(message: str) -> None:
    """One progress or log line at INFO on the ``metacal`` logger."""
    LOGGER.info(message)
