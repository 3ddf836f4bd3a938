"""``python -m pansharp_cli.cli``: the same as the ``pansharp`` script (torchrun runs it so)."""

from . import main

main()
