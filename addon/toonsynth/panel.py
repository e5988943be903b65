"""panel (filled in by the issues that need it)."""


def register():
    pass


def unregister():
    pass
