"""One error type for bad input, so every stage reports it the same way."""

from __future__ import annotations


class InputError(Exception):
    """Bad input: the message names the file and, where known, the field."""

    def __init__(self, file: str, message: str, field: str | None = None):
        self.file = str(file)
        self.field = field
        location = f"{self.file}: {field}" if field else self.file
        super().__init__(f"{location}: {message}")
