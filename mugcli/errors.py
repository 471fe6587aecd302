"""The one error type a user sees."""


class MugError(Exception):
    """A problem the user can fix. The message is one line: what failed, the value, what to do."""
