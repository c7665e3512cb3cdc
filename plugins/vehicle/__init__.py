"""The MuJoCo wheeled-vehicle backend (HMMWV-class) and its terrains."""

from plugins.vehicle import backend  # noqa: F401
