"""The command line's own error: an impossible request worded in its options (exit 2)."""

from ..errors import SettingError


class UsageError(SettingError):
    """The command line asks for something impossible (exit code 2)."""


class options:
    """Context: a SettingError about a parameter in `flags` (parameter -> option) becomes a
    UsageError naming the option, e.g. `--sag: unknown sag model 'x' (choose from none, trend)`."""

    def __init__(self, flags: dict):
        self.flags = flags

    def __enter__(self):
        return self

    def __exit__(self, kind, exc, tb):
        if isinstance(exc, SettingError) and not isinstance(exc, UsageError) and exc.setting in self.flags:
            raise UsageError(f"{self.flags[exc.setting]}: {exc.message}") from None
        return False
