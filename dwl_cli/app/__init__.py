"""One library call per command: load the inputs, check every option, run the work, commit it.

One module per command, named after it: :mod:`~dwl_cli.app.demonstrate`, :mod:`~dwl_cli.app.info`,
:mod:`~dwl_cli.app.practice`, :mod:`~dwl_cli.app.advise`, :mod:`~dwl_cli.app.evaluate`,
:mod:`~dwl_cli.app.relearn`, :mod:`~dwl_cli.app.reproduce`, :mod:`~dwl_cli.app.merge`,
:mod:`~dwl_cli.app.export`, :mod:`~dwl_cli.app.plot`, :mod:`~dwl_cli.app.check`; what they share is in
:mod:`~dwl_cli.app.common`, and :mod:`~dwl_cli.app.parallel` and :mod:`~dwl_cli.app.report` support
them.  Each call validates every input (naming the option) before it touches the store, runs the
simulation through the core, commits the result in one store transaction (practice: one per run)
and returns plain data (dataclasses, dicts) for the CLI to print.  Import the module you need; this
package re-exports nothing, so that importing one command loads only what it uses.
"""
