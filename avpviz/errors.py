"""The one exception type the library raises for bad input."""


class AVPDataError(ValueError):
    """Bad input: a file, column or value the library cannot use.

    The message is a single line that names the source (file name) and the
    problem, fit to show a user as it is (CLI stderr, the app's error line).
    """

    def __init__(self, message: str, source: str | None = None):
        message = " ".join(str(message).split())  # always one line
        if source:
            message = f"{source}: {message}"
        super().__init__(message)
        self.source = source
