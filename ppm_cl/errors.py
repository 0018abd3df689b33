"""One base class for every error ppm-cl reports to its user.

Each subclass keeps the built-in base it had (``ValueError`` or ``RuntimeError``), so code that
caught those still works; the CLI catches :class:`PpmClError` once and prints its message, which
names the file, field and value (or the numbers) that are wrong.
"""
from __future__ import annotations


class PpmClError(Exception):
    """Anything ppm-cl refuses or cannot do, with a message meant for the user."""
