"""The one error type a user sees."""


class MugError(Exception):
    """A problem the user can fix. The message is one line: what failed, the value, what to do."""


class InputChanged(MugError):
    """An input file changed while the run read it (a poses file read again image by image: posefile.PosesFile): the
    run stops with this one line rather than fail every image that follows."""
