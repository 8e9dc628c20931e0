"""cloudwing's test suite.  ``CLI`` is how a test execs the ``cloudwing`` command
(``tests.distributed.cloudwing`` runs it through the launcher's fork server)."""

from cloudwing.deploy.launch.stack import EXEC as CLI

__all__ = ["CLI"]
