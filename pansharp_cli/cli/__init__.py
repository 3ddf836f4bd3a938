"""The ``pansharp`` command line: parse, call one library function, map errors to exit codes.

One module per subcommand (``prepare``, ``infer``, ``train``, ``score``, ``info``), registered on the app of
:mod:`.common` in the order ``pansharp --help`` lists them. :func:`main` is the console script.
"""

from .common import app
from . import prepare, infer, train, score, info  # noqa: E402,F401  (each registers its command)

__all__ = ["app", "main"]


def main() -> None:
    """The ``pansharp`` console script and ``python -m pansharp_cli.cli``: :data:`app`, then the
    process ends without the interpreter's teardown when nothing is left to finish
    (:func:`.ending.finish`)."""
    from .ending import finish

    try:
        app()
    except SystemExit as e:
        finish(e.code)
    finish(0)
