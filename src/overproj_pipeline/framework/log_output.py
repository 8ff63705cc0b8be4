"""Where Kedro's log lines go, for ``conf/logging.yml``: on a terminal, Kedro's rich handler (colours, columns at the
terminal's width); anywhere else (a pipe, a file, CI), a plain handler that writes each record as one whole line.

Rich lays a record out in columns at the console's width, 80 when stdout is not a terminal, so a piped log wraps its
messages at about 50 characters; Kedro allows only logging's and its own handler classes in the logging config, so
the choice is made here, by the handlers' levels (``ext://`` values): the one that does not fit is switched off."""

from __future__ import annotations

import logging
import sys

OFF = logging.CRITICAL + 1  # above every level: the handler writes nothing


def _is_terminal() -> bool:
    try:
        return sys.stdout.isatty()
    except (AttributeError, ValueError):  # no stdout, or a closed one
        return False


TERMINAL = _is_terminal()
RICH_LEVEL = logging.INFO if TERMINAL else OFF
PLAIN_LEVEL = OFF if TERMINAL else logging.INFO
