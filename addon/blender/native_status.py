"""Whether the compiled core can be loaded here, and the message to show when it cannot."""


def native_error():
    """None when the compiled module loads, otherwise a one-line explanation for the user."""
    try:
        from .. import _native  # noqa: F401
    except ImportError as exc:  # NativeModuleError is an ImportError with a readable message
        return str(exc)
    return None
