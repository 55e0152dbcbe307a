"""Errors raised on bad user input: they name the cause, the CLI turns them into exit status 2."""


class ConfigError(ValueError):
    """A scene, tool or configuration file (or value) is invalid; the message names the field."""
