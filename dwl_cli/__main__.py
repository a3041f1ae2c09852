"""`python -m dwl_cli`: the same as the `dwl` command."""

import sys

try:
    from dwl_cli.entry import main
except KeyboardInterrupt:  # a Ctrl-C while the entry point itself is imported
    print("dwl: interrupted before any work was done.", file=sys.stderr)
    sys.exit(130)

main()
