"""One error type for bad input, so every stage reports it the same way."""

from __future__ import annotations


class InputError(Exception):
    """Bad input: the message names the file and, where known, the field."""

    def __init__(self, file: str, message: str, field: str | None = None):
        self.file = str(file)
        self.field = field
        location = f"{self.file}: {field}" if field else self.file
        super().__init__(f"{location}: {message}")

    def __reduce__(self):
        # Rebuilt from its state, not by calling __init__ again (whose arguments differ between subclasses),
        # so an error raised in a worker process reaches the stage as itself.
        return _restore, (type(self), self.args, self.__dict__)


def _restore(cls: type[InputError], args: tuple, state: dict) -> InputError:
    error = Exception.__new__(cls)
    error.args = args
    error.__dict__.update(state)
    return error
