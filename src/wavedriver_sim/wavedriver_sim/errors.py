"""Errors that report bad user input (as opposed to bugs)."""


class InputError(ValueError):
    """A parameter is out of range or unknown; the message names it and the allowed range.

    The CLI turns it into ``wavedriver <cmd>: error: <message>`` and exit code 2.
    """


def require(condition: object, message: str, *args: object) -> None:
    """Raise :class:`InputError` with ``message`` unless ``condition`` holds.

    ``args``, if any, are formatted into ``message`` (``str.format``) only when raising: for checks on
    a per-frame path, where an f-string would be built on every call.
    """
    if not condition:
        raise InputError(message.format(*args) if args else message)
