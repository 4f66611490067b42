"""User-facing errors: one line, no traceback (unless ``DBQL_DEBUG=1``)."""

from __future__ import annotations


class DbqlError(Exception):
    """An error caused by the user's input (names, files, values), shown as one line."""
