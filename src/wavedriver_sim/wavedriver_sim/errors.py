"""Errors that report bad user input (as opposed to bugs)."""


class InputError(ValueError):
    """A parameter is out of range or unknown; the message names it and the allowed range.

    The CLI turns it into ``wavedriver <cmd>: error: <message>`` and exit code 2.
    """


def require(condition: object, message: str) -> None:
    """Raise :class:`InputError` with ``message`` unless ``condition`` holds."""
    if not condition:
        raise InputError(message)
