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


def number_list(text: str, flag: str) -> tuple[float, ...]:
    """The comma-separated numbers of a flag's ``text`` in order (blank items skipped); InputError naming
    ``flag`` if one is not a number."""
    try:
        return tuple(float(t) for t in text.split(",") if t.strip())
    except ValueError:
        raise InputError(f"{flag} expects comma-separated numbers, got {text!r}") from None
