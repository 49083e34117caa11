"""The one error type users see for bad input: below every block, so that configs can raise it
without importing the scenario loader (which imports every config)."""


class ScenarioError(ValueError):
    """A scenario file, name, field or command-line argument is wrong; the message is one line
    meant for the user (it names the file, the scenario and the field)."""
