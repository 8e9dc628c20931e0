"""The roof: CLI, in-process loop, launchers and campaigns wire the other packages together."""
