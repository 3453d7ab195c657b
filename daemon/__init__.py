"""trinav: accuracy of three INS from their redundancy, as NMEA 0183 sentences."""

__version__ = "0.1.0"
