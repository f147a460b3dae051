"""vitlctl: vision-in-the-loop validation of autonomous ship-based UAV flight."""

__version__ = "0.1.0"
