"""kneepin: knee muscle and joint reaction forces by inverse dynamic optimization."""

__version__ = "0.1.0"
