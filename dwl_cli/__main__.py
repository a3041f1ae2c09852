"""`python -m dwl_cli`: the `dwl` command."""

from dwl_cli.entry import main

main()
