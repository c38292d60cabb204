"""Errors that the CLI turns into one-line messages and exit codes."""


class PayloadctlError(Exception):
    """Base error: bad or insufficient input data (exit code 3).

    `path` names the file the problem is in, when there is one.
    """

    exit_code = 3

    def __init__(self, message: str, path: str | None = None):
        super().__init__(message)
        self.message = message
        self.path = None if path is None else str(path)

    def __str__(self) -> str:
        return f"{self.path}: {self.message}" if self.path else self.message


class DataError(PayloadctlError):
    """The input data is bad, corrupt or insufficient (exit code 3)."""


class UsageError(PayloadctlError):
    """The command line asks for something impossible (exit code 2)."""

    exit_code = 2


class Interrupted(BaseException):
    """A signal (SIGINT, SIGTERM, SIGHUP) ended the command; a BaseException so that no
    `except Exception` swallows it. The CLI exits 128 + the signal number."""

    def __init__(self, signum: int):
        import signal

        super().__init__(signal.Signals(signum).name)
        self.signum = signum
