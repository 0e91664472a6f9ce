"""`python -m cli`: the `worldplan` command."""

from cli.main import main

main()
