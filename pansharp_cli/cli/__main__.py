"""``python -m pansharp_cli.cli``: the same app as the ``pansharp`` script (torchrun runs it so)."""

from . import app

app()
