"""Allow ``python -m app``."""

from app.cli import entry

entry()
