"""Argument parsers of the subcommands beyond ``trim``; handlers live in ``deploy.cmd_*``."""

from __future__ import annotations
