"""The command line's own error: an impossible request worded in its options (exit 2)."""

from ..errors import SettingError


class UsageError(SettingError):
    """The command line asks for something impossible (exit code 2)."""
