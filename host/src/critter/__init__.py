"""critter's host tool: the `critter` command line and its Python API.

`critter.Robot` is one robot link with the operations the commands are made of;
`critter.logs.read(path)` loads a pulled step log.
"""

__version__ = "0.1.0"

from critter import logs
from critter.robot import Robot

__all__ = ["Robot", "__version__", "logs"]
