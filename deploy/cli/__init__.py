"""The cloudwing command line: the parser of each subcommand and its handler."""
