"""`python -m cli`: the `worldplan` command."""

from worldplan.cli.main import main

main()
