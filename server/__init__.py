"""comanip server: study protocol, supervision of the control process, analysis."""

__version__ = "0.1.0"
