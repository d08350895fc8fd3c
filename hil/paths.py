"""Where the bundled robot description and scenarios live, installed or editable.

A wheel ships `urdf/` and `scenarios/` inside the package (`hil/urdf`, `hil/scenarios`); in a
source checkout or an editable install they sit beside the package at the top of the repository.
Both are found from the package's own location, never from the current directory.
"""

from importlib import resources
from pathlib import Path


def _data_dir(name: str) -> Path:
    packaged = Path(str(resources.files("hil"))) / name
    if packaged.is_dir():
        return packaged
    return Path(__file__).resolve().parent.parent / name


def urdf_dir() -> Path:
    """Directory holding the bundled URDF files."""
    return _data_dir("urdf")


def scenarios_dir() -> Path:
    """Directory holding the bundled scenario files."""
    return _data_dir("scenarios")


def bundled_scenario(name: str) -> Path:
    """Path of a bundled scenario by short name (`default`, `smoke`, `faults/jam`, ...)."""
    return scenarios_dir() / f"{name}.toml"


def default_scenario() -> Path:
    """Path of the bundled default scenario."""
    return bundled_scenario("default")


def robot_urdf() -> Path:
    """The bundled SCARA URDF."""
    return urdf_dir() / "scara.urdf"
