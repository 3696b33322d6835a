"""Error types: every bad input ERA refuses is one of these, with the bad field named."""

from __future__ import annotations


class EraError(Exception):
    """Base of every error ERA raises on purpose; the CLI prints it as one line."""


class ConfigError(EraError, ValueError):
    """A configuration field holds a value outside its allowed range."""

    def __init__(self, field: str, value: object, expected: str):
        self.field, self.value, self.expected = field, value, expected
        super().__init__(f"config field {field!r} = {value!r}: expected {expected}")


class InputError(EraError, ValueError):
    """An array handed to ERA (state, command, events) is malformed or not finite."""


class DataFormatError(EraError, ValueError):
    """A file on disk is truncated, corrupted, of another format version, or not ERA's."""


class UnknownNameError(EraError, KeyError):
    """A method, profile or other name is not one ERA knows."""

    def __init__(self, kind: str, name: str, known: list[str] | tuple[str, ...]):
        self.kind, self.name, self.known = kind, name, tuple(known)
        super().__init__(f"unknown {kind} {name!r}; known: {', '.join(sorted(self.known))}")

    def __str__(self) -> str:  # KeyError would quote the whole message
        return self.args[0]
