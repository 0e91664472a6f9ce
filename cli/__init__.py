"""The `worldplan` command line, on top of every other layer."""
