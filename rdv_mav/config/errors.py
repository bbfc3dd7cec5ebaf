"""Config errors: one line naming the file, the key and the reason."""


class ConfigError(ValueError):
    """A scenario file or a ``--set`` override is invalid; the message names the key and the fix."""
