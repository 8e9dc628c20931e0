"""Typed errors: every user mistake becomes one of these, with the offending key and value."""

from __future__ import annotations


class CloudwingError(Exception):
    """Base class; the CLI prints ``str(err)`` on one line and exits non-zero."""


class ConfigError(CloudwingError, ValueError):
    """A scenario, profile or airframe file holds an unknown key or a bad value."""

    def __init__(self, source: str, key: str, message: str) -> None:
        """``key`` empty: the message is of ``source`` itself (a file that is missing or
        exists already), said as "SOURCE MESSAGE"."""
        self.source = source
        self.key = key
        self.detail = message
        super().__init__(f"{source}: '{key}' {message}" if key else f"{source} {message}")


class StartFailure(ConfigError):
    """A node could not join the network (no router, a refused TLS link): nothing flew,
    so what it had set up for the run's recording is removed again."""


class AirframeError(ConfigError):
    """An airframe file is missing a value or holds a non-physical one."""


class PeersTimeout(CloudwingError):
    """A UAV's relay or Cloud did not come within ``--wait-for-peers-s`` (nothing flew)."""


class TrimError(CloudwingError):
    """No steady trim exists at the requested flight condition."""
