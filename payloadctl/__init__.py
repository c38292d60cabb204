"""payloadctl: from flight logs of a multirotor with a suspended payload to identified models and swing-damping controllers."""

__version__ = "0.1.0"
