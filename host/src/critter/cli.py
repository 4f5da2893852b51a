"""The ``critter`` command line."""

from pathlib import Path
from typing import Annotated

import typer

from critter import bank_cli, cli_common, commands, keys, mavlink, serve, trial
from critter.demo import cli as demo_cli
from critter.mdp.cli import app as mdp_app
from critter.studies.cli import register as register_studies

app = cli_common.CritterApp(
    help="critter: GQ(lambda) learners on a robot, from the host.",
    no_args_is_help=True,
    # Markdown joins the lines of a docstring paragraph, so --help reflows to the terminal.
    rich_markup_mode="markdown",
    # Errors are one line that names the fix (critter.cli_common.command), never a traceback.
    pretty_exceptions_enable=False,
)
app.add_typer(mdp_app, name="mdp")
app.add_typer(keys.app, name="keys")
commands.register(app)
bank_cli.register(app)
trial.register(app)
mavlink.register(app)
serve.register(app)
demo_cli.register(app)
register_studies(app)


@app.callback()
def main(
    serve_socket: Annotated[
        Path | None,
        typer.Option(
            "--serve",
            help="Talk to the robot through the `critter serve` at this socket. Default: "
            "CRITTER_SERVE, else ./runs/serve.sock when a serve listens there.",
            show_default=False,
        ),
    ] = None,
) -> None:
    """Subcommands are verbs; every one has --help. Robot commands take --link and --key (or
    CRITTER_LINK / CRITTER_KEY, or link and key in ./critter.toml) and --json; while a
    `critter serve` runs they go through it (`--serve`, CRITTER_SERVE, ./runs/serve.sock)."""
    cli_common.SERVE_SOCKET[0] = serve_socket


@app.command()
def version() -> None:
    """Print the host tool's version and the learner core's."""
    import critter_learn
    from critter import __version__

    typer.echo(f"critter {__version__} (learner core {critter_learn.__version__})")
