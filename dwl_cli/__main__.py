"""`python -m dwl_cli`: the same as the `dwl` command (its entry point, :mod:`dwl_cli.entry`)."""

from dwl_cli.entry import main

main()
