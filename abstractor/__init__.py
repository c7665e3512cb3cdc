"""abstractor: declarative neural reduced-dynamics abstractions of robots."""

__version__ = "0.1.0"
