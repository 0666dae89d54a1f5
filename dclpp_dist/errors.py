"""The one exception type for user mistakes: the CLI prints its message on one line, exit 2."""


class UserError(Exception):
    """A mistake in what the user asked for (bad path, bad value, unknown variant)."""
