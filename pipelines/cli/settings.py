"""What every command shares about settings: ``--show-config [--json]`` (every key of its config
tree with value, default, unit and doc, printed instead of running: required arguments may then be
left out), the old forms' notices, and the methods as a lazy click choice (read from the registry
only when a value is checked or help is shown, so a command starts without importing them)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import click


class ConfigCommand(click.Command):
    """A command whose required arguments and options may be left out with ``--show-config``."""

    def parse_args(self, ctx: click.Context, args: list[str]) -> list[str]:
        if "--show-config" not in args:
            return super().parse_args(ctx, args)
        required = [p for p in self.params if p.required]
        for p in required:
            p.required = False
        try:
            return super().parse_args(ctx, args)
        finally:
            for p in required:
                p.required = True


def show_config_options(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Add ``--show-config`` and ``--json`` to a `ConfigCommand`."""
    fn = click.option("--json", "as_json", is_flag=True, help="With --show-config: a JSON list of {key, value, default, unit, doc}.")(fn)
    return click.option("--show-config", is_flag=True, help="Print every setting (--set GROUP.KEY=VALUE) with its value, default, "
                        "unit and doc, and exit; the required arguments may be left out.")(fn)  # fmt: skip


def print_config(cfg: Any, as_json: bool) -> None:
    """Print the config tree `cfg` (`common.config_docs.show_config_text`)."""
    from common.config_docs import show_config_text

    click.echo(show_config_text(cfg, as_json))


def echo_notices(notices: Sequence[str]) -> None:
    """The one-line notices of old setting forms, on stderr."""
    for n in notices:
        click.echo(f"Notice: {n}", err=True)


class MethodChoice(click.ParamType):
    """A registered method (`pipelines.episode.registry`)."""

    name = "method"

    def get_metavar(self, param: click.Parameter, ctx: click.Context | None = None) -> str:
        return "METHOD"

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Any:
        from common.errors import PompError
        from pipelines.episode.registry import is_address, method, names

        if not isinstance(value, str):
            return value
        if is_address(value):  # an outside policy (`pipelines.methods.outside`)
            try:
                method(value)
            except PompError as exc:
                self.fail(str(exc), param, ctx)
        elif value not in names():
            self.fail(f"{value!r} is not a method; choose from {', '.join(names())}", param, ctx)
        return value
