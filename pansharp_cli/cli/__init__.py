"""The ``pansharp`` command line: parse, call one library function, map errors to exit codes.

One module per subcommand (``prepare``, ``infer``, ``train``, ``score``, ``info``), registered on the app of
:mod:`.common` in the order ``pansharp --help`` lists them.
"""

from .common import app
from . import prepare, infer, train, score, info  # noqa: E402,F401  (each registers its command)

__all__ = ["app"]
