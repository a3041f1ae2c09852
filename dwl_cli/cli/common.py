"""The typer app, the options several commands share, and the output helpers of every command.

Option values with a fixed set of names (update rules, advisors, formats, figures...) are
:class:`Names`: a choice whose names are read from their one home in the core or app layer when a
command first needs them, so that `dwl --help` imports neither the core nor the store.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import inspect
import json
import math
import sys
import textwrap
import typing
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, NoReturn, TypeVar

import typer
from rich.console import Console
from typer.core import TyperArgument, TyperCommand, TyperGroup, TyperOption

from dwl_cli import __version__, install_extra
from dwl_cli import cancel
from dwl_cli.app.settings import RENAMED
from dwl_cli.errors import DwlError

_UsageError = typer.BadParameter.__mro__[1]  # click's UsageError (typer's own click), which typer does not export by name



class _Option(TyperOption):
    """An option as `--help` shows it: a flag without a type (it takes no value), a :class:`Names` choice
    without a metavar of its own by its names (read from their home only when the help is drawn)."""

    def display_type_rich(self, ctx: typer.Context) -> str | None:
        if self.is_flag:
            return None
        names = getattr(getattr(self.type_descriptor, "parameter_info", None), "parser", None)
        split = _lines if getattr(ctx.command, "rich_markup_mode", None) is not None else (lambda text, sep: text)
        if isinstance(names, Names) and self.metavar is None:
            return split("|".join(names.names), "|")
        shown = super().display_type_rich(ctx)
        return split(shown, "|") if self.metavar and shown else shown


    def get_help_record(self, ctx: typer.Context) -> tuple[str, str] | None:
        """click's plain help (:meth:`_Plain.format_help`): rich markup's escaped ``\\[`` as a plain ``[``; a
        choice whose names would make the option's head wider than the terminal lists them in its text."""
        record = super().get_help_record(ctx)
        if record is None:
            return None
        head, text = record[0], record[1].replace("\\[", "[")
        shown = head.split()[-1]
        if "|" in shown and len(head) + 2 > Console().width:  # too wide a head: the names lead the help text
            head = head[: -len(shown)] + (self.name or "value").upper()
            text = f"One of: {', '.join(shown.split('|'))}. {text}"
        return head, text


def _lines(text: str, sep: str, width: int = 20) -> str:
    """``text`` broken after ``sep`` into lines of at most ``width`` characters where it can be (a narrow
    help column then wraps between two names, not inside one)."""
    lines = [""]
    for part in text.split(sep):
        piece = part if lines[-1] == "" else sep + part
        if lines[-1] and len(lines[-1]) + len(piece) > width:
            lines[-1] += sep
            lines.append(part)
        else:
            lines[-1] += piece
    return "\n".join(lines)


class _Argument(TyperArgument):
    """An argument as `--help` shows it: by its metavar alone (``SHARD...``), not by a Python type
    (``<list[Path]>``), and in the usage line without braces (``dwl merge [OPTIONS] SHARD...``)."""

    def display_type_rich(self, ctx: typer.Context) -> str | None:
        return None if self.metavar else super().display_type_rich(ctx)

    def get_usage_pieces(self, ctx: typer.Context) -> list[str]:
        name = self.metavar or (self.name or "").upper()
        if self.nargs != 1 and not name.endswith("..."):
            name += "..."
        return [name if self.required else f"[{name}]"]


def _shown_plainly(params: Iterable[Any]) -> None:
    """Make typer's options and arguments :class:`_Option` and :class:`_Argument` (how help shows them)."""
    for p in params:
        if type(p) is TyperOption:
            p.__class__ = _Option
        elif type(p) is TyperArgument:
            p.__class__ = _Argument


class _Plain:
    """Help of a command or of the group: its options and arguments (--help and typer's completion options
    too) shown by :func:`_shown_plainly`."""

    def get_params(self, ctx: typer.Context) -> list[Any]:
        params = super().get_params(ctx)  # type: ignore[misc]
        _shown_plainly(params)
        return params

    def format_help(self, ctx: typer.Context, formatter: Any) -> None:
        """Below :data:`PLAIN_HELP_BELOW` columns, click's plain help (names whole, text wrapped between words)
        instead of typer's rich panels, whose table cuts names it cannot fit."""
        if Console().width >= PLAIN_HELP_BELOW:
            return super().format_help(ctx, formatter)  # type: ignore[misc]
        mode, self.rich_markup_mode = self.rich_markup_mode, None  # type: ignore[attr-defined]
        try:
            return super().format_help(ctx, formatter)  # type: ignore[misc]
        finally:
            self.rich_markup_mode = mode  # type: ignore[attr-defined]


PLAIN_HELP_BELOW = 100
"""The terminal width below which `--help` is click's plain help."""


class _HelpFormatter(typer.Context.formatter_class):  # type: ignore[misc, name-defined]
    """click's plain help, wrapped between words only: a name with a hyphen (``softmax-mean``,
    ``--teacher-file``) is never split across lines, and a word is broken only if longer than its column."""

    def write_text(self, text: str) -> None:
        width, indent = max(self.width - self.current_indent, 11), " " * self.current_indent
        for i, para in enumerate(p for p in text.split("\n\n") if p.strip()):
            self.write("\n" if i else "")
            self.write("".join(f"{line}\n" for line in _wrap(" ".join(para.split()), width, indent, indent)))

    def write_dl(self, rows: Any, col_max: int = 30, col_spacing: int = 2) -> None:
        rows = list(rows)
        col_max = min(col_max, max(self.width // 3, 16))  # a narrow terminal: more room for the text
        first = min(max((len(r[0]) for r in rows), default=0), col_max) + col_spacing
        pad = " " * (first + self.current_indent)
        for name, text in rows:
            self.write(f"{'':>{self.current_indent}}{name}")
            if not text:
                self.write("\n")
                continue
            lines = _wrap(" ".join(text.split()), max(self.width - first - 2, 10), "", pad)
            lead = " " * (first - len(name)) if len(name) <= first - col_spacing else "\n" + pad
            self.write(lead + "".join(f"{line}\n" for line in lines))


def _wrap(text: str, width: int, first: str, rest: str) -> list[str]:
    """``text`` in lines of ``width`` cells after their indent (``first`` on the first line, ``rest`` on the
    others), broken between words only, never at a hyphen."""
    lines = textwrap.wrap(text, width, break_on_hyphens=False)
    return [(first if i == 0 else rest) + line for i, line in enumerate(lines)]


class _Context(typer.Context):
    """Every dwl command's context: its plain help is :class:`_HelpFormatter`'s."""

    formatter_class = _HelpFormatter


class Command(_Plain, TyperCommand):
    """Every dwl command's class (:data:`dwl_cli.cli.COMMANDS` registers them with it).  It takes an option's
    old name (:data:`ALIASES`) as the new one; `--help` shows the new name alone."""

    context_class = _Context

    def parse_args(self, ctx: typer.Context, args: list[str]) -> list[str]:
        names = {o for p in self.params for o in getattr(p, "opts", ())}
        return super().parse_args(ctx, renamed(args, names))


ALIASES: dict[str, str] = {f"--{old.replace('_', '-')}": f"--{new.replace('_', '-')}" for old, new in RENAMED.items()}
"""Old option names -> new (:data:`dwl_cli.app.settings.RENAMED`), still taken but not shown."""


def renamed(args: list[str], names: set[str]) -> list[str]:
    """``args`` with each old option name (``--eval-runs`` or ``--eval-runs=5``) before a ``--`` written as
    its new one, where the command has the new one (``names``: its option names)."""
    out = list(args)
    for i, a in enumerate(out):
        if a == "--":
            break
        name, eq, value = a.partition("=")
        if name in ALIASES and ALIASES[name] in names:
            out[i] = ALIASES[name] + eq + value
    return out


class _Group(_Plain, TyperGroup):
    """Turns dwl errors into one stderr line and an exit code; lists commands in definition order."""

    context_class = _Context

    def list_commands(self, ctx: typer.Context) -> list[str]:
        return list(self.commands)

    def invoke(self, ctx: typer.Context) -> Any:
        cancel.started()
        try:
            return super().invoke(ctx)
        except DwlError as e:
            typer.echo(f"dwl: error: {e}", err=True)
            raise typer.Exit(e.exit_code) from None
        except _UsageError as e:  # a bad option of a command: one line too, not a framed box
            _usage_line(e)
        except KeyboardInterrupt:
            typer.echo(cancel.interrupted(), err=True)
            raise typer.Exit(130) from None

    def make_context(self, info_name: str | None, args: list[str], parent: typer.Context | None = None,
                     **extra: Any) -> typer.Context:
        """Parsing the command line (which imports typer's own modules lazily): a Ctrl-C here is one line too,
        where typer would exit 130 without a word."""
        try:
            return super().make_context(info_name, args, parent=parent, **extra)
        except _UsageError as e:  # a bad option of `dwl` itself (`dwl --badopt`): the same one line
            _usage_line(e)
        except KeyboardInterrupt:
            typer.echo(cancel.interrupted(before_work=True), err=True)
            raise typer.Exit(130) from None


def _usage_line(e: Exception) -> NoReturn:
    """A usage error as one stderr line naming the help to read, and exit 2."""
    ctx = getattr(e, "ctx", None)
    where = f"dwl {ctx.info_name}" if ctx is not None and ctx.parent is not None else "dwl"
    message = " ".join(e.format_message().split())  # type: ignore[attr-defined]
    typer.echo(f"dwl: error: {message} (see '{where} --help')", err=True)
    raise typer.Exit(2) from None


app = typer.Typer(
    cls=_Group,
    help="Demonstration Weight Learning: learn to drive a racetrack from demonstration sources of unequal reliability.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=True,
)

StoreOpt = typer.Option(Path("dwl-store"), "--store", envvar="DWL_STORE", help="The experiment's store, a directory ($DWL_STORE).")
JsonOpt = typer.Option(False, "--json", help="JSON Lines on stdout instead of a table.")
QuietOpt = typer.Option(False, "--quiet", "-q", help="No progress bar on stderr (errors still go there). Every command takes it.")
LockOpt = typer.Option(30.0, "--lock-timeout", min=0.0, help="Seconds to keep retrying a commit while other dwl processes commit first.")
SeedOpt = typer.Option(0, "--seed", min=0, help="Seed; run i draws its numbers from (seed, i).")
WorkersOpt = typer.Option(1, "--workers", help="Local processes to spread the independent runs over (same numbers).")
SchedulerOpt = typer.Option(None, "--scheduler", help="Send the runs to a Dask scheduler, e.g. tcp://host:8786 "
                            f"(needs {install_extra('dask')})".replace("[", "\\[") + ".")
ShardOpt = typer.Option(None, "--shard", help="Run only shard I/N and write a shard file for `dwl merge` "
                        "(default: I = $SLURM_ARRAY_TASK_ID, N = $SLURM_ARRAY_TASK_COUNT; 'none' ignores them).")
ShardOutOpt = typer.Option(None, "--shard-out", help="The shard file to write (default: <store>.shard-I-of-N.json).")


class Names:
    """An option's value that must be one of a set of names kept in the core or app layer.

    ``load()`` returns the names; it imports their home inside itself and is called only when a value
    is parsed or completed, so that building the command line (and `dwl --help`) imports neither the
    core nor the store (start-up time).  Use it through :func:`choice`.
    """

    def __init__(self, load: Callable[[], Iterable[str]]) -> None:
        self._load = load
        self._names: tuple[str, ...] | None = None

    @property
    def names(self) -> tuple[str, ...]:
        if self._names is None:
            self._names = tuple(self._load())
        return self._names

    def __call__(self, value: str) -> str:
        if value not in self.names:
            raise typer.BadParameter(f"'{value}' is not one of {', '.join(repr(n) for n in self.names)}.")
        return value

    def complete(self, incomplete: str) -> list[str]:
        return [n for n in self.names if n.startswith(incomplete)]


def choice(default: Any, *decls: str, names: Callable[[], Iterable[str]], help: str, metavar: str | None = None) -> Any:
    """A typer option whose value is one of ``names()`` (checked when parsed, completed in the shell);
    `--help` lists the names (``a|b|c``) unless a ``metavar`` is given (for a long list its help text gives)."""
    n = Names(names)
    return typer.Option(default, *decls, parser=n, autocompletion=n.complete, metavar=metavar, help=help)


def _rules() -> tuple[str, ...]:
    from dwl_cli.core.weights import RULES  # lazy: start-up time

    return tuple(RULES)


UpdateOpt = choice("paper", "--update", names=_rules, metavar="RULE",
                   help="Weight update rule: paper (Eq. 3-7, the reproduction), baseline, normalized, "
                        "softmax-mean (recommended: learns which source to trust), exp3-task, explore-commit (each source tried, then the best), "
                        "local (trust that depends on the state). `dwl reproduce --scenario all` compares them.")
EtaOpt = typer.Option(None, "--eta", show_default=False, help="Learning rate of the weight update (default: the rule's own: 1 for paper, baseline and normalized, 30 for softmax-mean, 300 for local, 2 for exp3-task; explore-commit ignores it).")
SelectOpt = typer.Option(None, "--select", metavar="step|segment:N|run", show_default=False,
                         help="When the policy draws the source that acts: every step (paper), every N steps, or once per run (default: the rule's own: run for softmax-mean, exp3-task and explore-commit, else step).")
GammaOpt = typer.Option(None, "--gamma", show_default=False, help="Exp3 exploration mixed into each draw, in [0, 1) (default: the rule's own: 0.3 for softmax-mean and exp3-task, 0.1 for local, else 0).")
JudgeOpt = typer.Option("expert", "--judge", help="Profile whose eye the scripted advisor judges with.")
ConfirmSourceOpt = typer.Option("C", "--confirm-source", help="Source tag of confirmed data.")
AdviceSourceOpt = typer.Option("A", "--advice-source", help="Source tag of advice-corrected data.")


F = TypeVar("F", bound=Callable[..., None])


def option(*decls: str, **kw: Any) -> Any:
    """A typer option whose default is the settings field's (:func:`takes` fills it in)."""
    return typer.Option(None, *decls, **kw)


def takes(settings: type, options: Mapping[str, Any], order: tuple[str, ...] = (),
          **others: tuple[Any, Any]) -> Callable[[F], F]:
    """Declare a command ``fn(settings, **others)`` that takes one frozen dataclass of :mod:`dwl_cli.app.settings`.

    ``options`` maps each field of ``settings`` to its typer option (:func:`option`, :func:`choice` or one of
    the shared options above); the option's type and default are the field's.  ``others`` are the options
    that are not settings (the store, ``--json``, ``--quiet``): name -> (type, typer option or argument); the
    store (or ``out``) and arguments come first in `--help`, the others last.  typer reads the signature made here; the command is called with ``settings(**fields)`` and the others.
    """
    fields = {f.name: f for f in dataclasses.fields(settings)}
    hints = typing.get_type_hints(settings)
    missing = set(fields) - set(options)
    if missing:
        raise TypeError(f"{settings.__name__}: no option for {sorted(missing)}")

    def decorate(fn: F) -> F:
        def param(name: str, info: Any, kind: Any) -> inspect.Parameter:
            return inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, default=info, annotation=kind)

        lead = [n for n, (_, info) in others.items() if n in ("store", "out") or isinstance(info, typer.models.ArgumentInfo)]
        params = [param(n, others[n][1], others[n][0]) for n in lead]
        for name, info in options.items():
            info = copy.copy(info)
            if fields[name].default is not dataclasses.MISSING:  # a required field keeps the option's ...
                info.default = fields[name].default
            params.append(param(name, info, hints[name]))
        params += [param(n, info, kind) for n, (kind, info) in others.items() if n not in lead]
        if order:  # ``order``: every parameter's name, in another order for `--help`
            params.sort(key=lambda p: order.index(p.name))

        @functools.wraps(fn)
        def command(**values: Any) -> None:
            fn(settings(**{n: values.pop(n) for n in options}), **values)

        command.__signature__ = inspect.Signature(params)  # type: ignore[attr-defined]
        command.__annotations__ = {}
        del command.__wrapped__  # typer reads the signature above, not fn's
        return command  # type: ignore[return-value]

    return decorate


def _version(value: bool) -> None:
    if value:
        typer.echo(f"dwl {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Print the version and exit."),
) -> None:
    """Demonstration Weight Learning (Argall, Browning and Veloso, ICRA 2009)."""


# ---------------------------------------------------------------- output helpers
def plain(v: Any) -> Any:
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    return v


WRAP = "wrap"
"""A column of :func:`emit_rows` (its third element) or :func:`print_table` that is long text (a description):
it wraps between words in the width the other columns leave it."""

WRAP_MIN = 16
"""The narrowest a :data:`WRAP` column gets in a table (narrower, the table is stacked)."""


def emit_rows(rows: list[dict], as_json: bool, title: str, columns: list[tuple[str, ...]]) -> None:
    """Rows to stdout: JSON Lines (every key of each row), or a table of ``columns`` (:func:`print_table`):
    (key, header) or (key, header, format spec of its numbers; default :func:`cell`'s, or :data:`WRAP`)."""
    if as_json:
        for r in rows:
            sys.stdout.write(json.dumps({k: plain(v) for k, v in r.items()}) + "\n")
        return
    kinds = []
    for key, _, *spec in columns:
        numeric = bool(rows) and isinstance(rows[0].get(key), (int, float))
        kinds.append(WRAP if spec == [WRAP] else "number" if numeric else "name")
    print_table(title, [head for _, head, *_ in columns],
                [[cell(r.get(key), *(s for s in spec if s != WRAP)) for key, _, *spec in columns] for r in rows], kinds)


def print_table(title: str, heads: list[str], rows: list[list[str]], kinds: list[str]) -> None:
    """A titled table on stdout that never cuts a value: ``kinds[i]`` is "number" (right-aligned), "name" or
    :data:`WRAP`.

    The one rule of every dwl table: numbers and names are shown whole on one line (their columns are as
    wide as their widest value); when the terminal is narrower than the table, first the :data:`WRAP` columns
    wrap (down to :data:`WRAP_MIN`), then the headers wrap between their words; if the table is still too
    wide, it is stacked: each row a block of "Header: value" lines (a "± std" column joins the line before it).
    """
    from rich.table import Column, Table  # lazy: start-up time
    from rich.text import Text  # lazy: start-up time

    out = stdout_console()
    out.print(Text(title, style="table.title"))
    widths = fit_columns(out.width, heads, rows, [k == WRAP for k in kinds])
    if widths is None:
        for line in stacked(heads, rows, out.width):
            out.print(line, markup=False, highlight=False, soft_wrap=True)
        return
    table = Table(*(Column(Text(h, style="table.header"), width=w, overflow="fold",
                           justify="right" if k == "number" else "left")
                    for h, w, k in zip(heads, widths, kinds)))
    for r in rows:
        table.add_row(*(Text(v) for v in r))
    out.print(table)


def fit_columns(width: int, heads: list[str], rows: list[list[str]], wrap: list[bool]) -> list[int] | None:
    """The widths of a table's columns within ``width`` terminal cells (borders and padding included), by
    :func:`print_table`'s rule; None when the table must be stacked."""
    from rich.cells import cell_len  # lazy: start-up time

    def longest(texts: Iterable[str], words: bool) -> int:
        return max((cell_len(w) for t in texts for w in (t.split() if words else [t])), default=1)

    natural = [max(longest([h], False), longest((r[i] for r in rows), False)) for i, h in enumerate(heads)]
    least = [min(natural[i], max(WRAP_MIN, longest([h, *(r[i] for r in rows)], True))) if wrap[i]
             else max(longest([h], True), longest((r[i] for r in rows), False)) for i, h in enumerate(heads)]
    widths = list(natural)
    excess = sum(widths) + 3 * len(widths) + 1 - width
    order = [i for i in range(len(heads)) if wrap[i]]
    order += sorted((i for i in range(len(heads)) if not wrap[i]), key=lambda i: least[i] - natural[i])
    for i in order:
        take = max(0, min(excess, widths[i] - least[i]))
        widths[i] -= take
        excess -= take
    return None if excess > 0 else widths


def stacked(heads: list[str], rows: list[list[str]], width: int) -> list[str]:
    """A table too wide for ``width`` as lines of "Header: value", one block per row (the first line of a block
    unindented), each wrapped between words within ``width``; a header starting with "±" joins the line before it."""
    lines: list[str] = []
    for r in rows:
        block: list[str] = []
        for head, value in zip(heads, r):
            if head.startswith("±") and block:
                block[-1] += f" ± {value}"
            else:
                block.append(f"{'  ' if block else ''}{head}: {value}")
        for line in block:
            indent = " " * (len(line) - len(line.lstrip()) + 4)
            lines += textwrap.wrap(line, width, subsequent_indent=indent, break_on_hyphens=False,
                                   drop_whitespace=True) or [line]
    return lines


def terminal_width() -> int | None:
    """The width of the terminal stdout is (lines that break between their fields fit it), None when piped."""
    c = Console()
    return c.width if c.is_terminal else None


def say(text: str, err: bool = False) -> None:
    """A message line on stdout (or stderr): on a terminal broken between words to fit its width, else one line."""
    c = Console(stderr=err)
    typer.echo("\n".join(textwrap.wrap(text, c.width, break_long_words=False, break_on_hyphens=False))
               if c.is_terminal else text, err=err)


def stdout_console() -> Console:
    """stdout for tables and text: the terminal's width (text wraps between words), or wide enough not to cut
    cells when piped (and text lines not wrapped)."""
    c = Console()
    return c if c.is_terminal else Console(soft_wrap=True, width=160)


def cell(v: Any, spec: str = ".3f") -> str:
    """A table cell: a float by ``spec``, None as "-"."""
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:{spec}}"
    return str(v)


STD = ".4f"
"""How the tables show a standard deviation (the spread columns): one more decimal than the means, so that a
spread of a few thousandths (speeds over test runs: about 0.002 m/s) keeps two significant digits."""


def show_shard(res: dict, as_json: bool) -> None:
    """A shard file written (evaluate, relearn-weights, reproduce): where, which share, and how to merge."""
    if as_json:
        sys.stdout.write(json.dumps(res) + "\n")
        return
    what = next(k for k in ("runs", "repeats", "seeds") if k in res)
    i, n = res["shard"]
    typer.echo(f"shard {i}/{n} ({res['kind']}, {what} {', '.join(map(str, res[what]))}) -> {res['shard_file']}; "
               f"when all {n} shards are written, combine them with `dwl merge`.")
