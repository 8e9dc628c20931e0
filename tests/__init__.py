"""cloudwing's test suite.  ``CLI`` is how a test runs the ``cloudwing`` command."""

import sys

CLI = (sys.executable, "-m", "cloudwing.deploy.cli.main")
