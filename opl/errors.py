"""The OPL error family. The CLI prints an `OplError` as one line and exits with code 2."""


class OplError(Exception):
    """Base of every error caused by the user's input or an infeasible request (not by a bug)."""


class ConfigError(OplError):
    """A scene file, CLI option or parameter set is malformed or out of range."""


class GeometryError(OplError):
    """A mesh or geometric input is empty, non-finite, degenerate or implausible."""


class PlanningError(OplError):
    """No spray path could be planned for the request."""


class KinematicsError(OplError):
    """A pose cannot be reached, or a joint value is out of limits."""


class TimingError(OplError):
    """A path cannot be timed within the robot's limits."""


def require(condition: bool, message: str, error: type[OplError] = ConfigError) -> None:
    """Raise `error(message)` unless `condition` holds."""
    if not condition:
        raise error(message)
