"""uavmec: digital twin of a UAV mobile-edge IoT data-processing network."""

__version__ = "0.1.0"
