"""The library's errors: builtin exception types (ValueError) that carry the file they concern.

The CLI turns them into one-line messages and exit codes (3 for DataError, 2 for SettingError);
a library user catches them as ValueError or by their own names.
"""


class PayloadctlError(Exception):
    """Base error of payloadctl. `path` names the file the problem is in, when there is one;
    `exit_code` is the CLI's exit status for it."""

    exit_code = 3

    def __init__(self, message: str, path: str | None = None):
        super().__init__(message)
        self.message = message
        self.path = None if path is None else str(path)

    def __str__(self) -> str:
        return f"{self.path}: {self.message}" if self.path else self.message


class DataError(PayloadctlError, ValueError):
    """The input data are bad, corrupt or insufficient (the CLI exits 3)."""


class WindowError(DataError):
    """The flight is too short for a window of a fit or score. `window` names it ("test",
    "horizon", "validation", "training", "delays"), for the CLI to name the option that changes it."""

    def __init__(self, message: str, window: str, path: str | None = None):
        super().__init__(message, path)
        self.window = window


class SettingError(PayloadctlError, ValueError):
    """A function was asked for something impossible: an unknown method, contradictory settings,
    an output that cannot be written (the CLI exits 2). `setting` names the parameter at fault,
    where there is one, for the CLI to name its option."""

    exit_code = 2

    def __init__(self, message: str, path: str | None = None, setting: str | None = None):
        super().__init__(message, path)
        self.setting = setting


class Interrupted(BaseException):
    """A signal (SIGINT, SIGTERM, SIGHUP) ended the command; a BaseException so that no
    `except Exception` swallows it. The CLI exits 128 + the signal number."""

    def __init__(self, signum: int):
        import signal

        super().__init__(signal.Signals(signum).name)
        self.signum = signum
