"""`python -m dwl_cli`: the same as the `dwl` command."""

from dwl_cli.cli import main

main()
