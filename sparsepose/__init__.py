"""sparsepose: full-body pose from five body-worn IMUs, trained in Python, run in fixed point on an MCU."""

__version__ = "0.1.0"
