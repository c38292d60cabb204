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


#: window (errors.WindowError.window) -> the options that change it
WINDOW_OPTIONS = {
    "test": "--test-seconds",
    "horizon": "--horizon-seconds (or --test-seconds, --delays)",
    "validation": "--validation-seconds or --folds (or --test-seconds, --horizon-seconds, --select-on test)",
    "training": "--train-seconds",
    "flight": "--test-seconds, --horizon-seconds, --delays and --select-on test",
}


def window_error(exc, path, flags: dict | None = None) -> "DataError":
    """A DataError for `path`: a WindowError's message naming the option that changes its window
    (WINDOW_OPTIONS, updated by the command's own `flags`); any other DataError as it is."""
    from ..errors import DataError, WindowError

    options = {**WINDOW_OPTIONS, **(flags or {})}
    if isinstance(exc, WindowError) and exc.window in options:
        suggested = getattr(exc, "suggestion", None)
        if exc.window == "flight" and suggested is not None:
            return DataError(f"{exc.message}: these would fit: --test-seconds {suggested.test_seconds:g} "
                             f"--horizon-seconds {suggested.horizon_seconds:g} --delays {suggested.delays[0]}:"
                             f"{suggested.delays[1]} --select-on test", exc.path or path)
        return DataError(f"{exc.message} (the {exc.window} window: change it with {options[exc.window]})",
                         exc.path or path)
    return DataError(exc.message, exc.path or path)
