"""Built-in shield plugins (importing this registers them)."""

from plugins.shields import fk_clearance  # noqa: F401
