from dwl_cli.cli import main

main()
