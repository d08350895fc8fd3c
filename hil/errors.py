"""Exception types that map onto the command's exit codes."""


class HilError(Exception):
    """Base class of every error the testbed raises on purpose."""


class ConfigError(HilError):
    """Bad user input (scenario, CSV, flag value): exit code 2, one line, no traceback."""


class UnreachableError(HilError):
    """A target lies outside the arm's geometric reach."""


class PlanningError(HilError):
    """A motion cannot be planned within the robot's limits."""
