"""pansharp as a STAC task: a payload of Items in, a payload of pansharpened Items out (``stactask``).

STAC pipelines (Cirrus, Argo workflows, stac-utils' ``stactask``) hand a *payload* from task to task:
a FeatureCollection of Items with a ``process`` block whose ``tasks.pansharp`` (and the workflow's
``workflow_options``) are the task's parameters. :class:`PansharpTask`:

- ``validate`` refuses a payload with no Item, an Item whose pan and MS assets cannot be told apart
  (as ``infer ITEM.json`` finds them: :mod:`io.stac_in`), or a parameter that is not an option of
  ``infer`` (each refusal names the Item or the parameter);
- ``process`` fuses each Item with :func:`items.fuse_item` (local, ``file://`` or remote hrefs, as
  ``infer`` reads them) into the ``output_dir`` parameter (default: the task's work folder),
  as Cloud-Optimized GeoTIFFs unless ``cog: false``, and returns the derived Items (their asset
  hrefs absolute); with uploading on and the payload's ``upload_options`` set, their assets go
  where those say (``stactask``'s own upload).

Its command line is ``stactask``'s: ``pansharp-stac-task run payload.json --local`` (the output
payload in ``local-output/output-payload.json``); ``stactask`` is the optional extra ``stac-task``.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from stactask import Task
from stactask.exceptions import FailedValidation

from ... import __version__
from ...errors import PansharpError, UsageError

TASK_ONLY = ("output_dir",)  # parameters of the task itself, not of infer


def _infer_fields() -> set[str]:
    """infer's options a payload may set: all but what fuse_item sets, and the quicklook."""
    from .items import SET_HERE
    from .request import InferRequest

    return {f.name for f in dataclasses.fields(InferRequest) if f.init} - set(SET_HERE) - {"preview"}


class PansharpTask(Task):
    """``stactask`` Task: each Item of the payload fused by ``infer`` (module docstring)."""

    name = "pansharp"
    description = "Pansharpen each Item's MS with its pan (pansharp infer), STAC in, STAC out"
    version = __version__

    def validate(self) -> bool:
        import json
        import tempfile

        from ...io.stac_in import read_stac_scene

        unknown = sorted(set(self.parameters) - _infer_fields() - set(TASK_ONLY))
        if unknown:
            raise FailedValidation(f"parameters {', '.join(unknown)}: not options of pansharp infer "
                                   f"(choose from {', '.join(sorted(_infer_fields() | set(TASK_ONLY)))})")
        items = self.payload.items_as_dicts
        if not items:
            raise FailedValidation("the payload has no Item")
        from .items import item_as_read

        for d in items:
            try:
                with tempfile.TemporaryDirectory(prefix="pansharp-validate-") as tmp:
                    p = Path(tmp) / "item.json"  # as fuse_item will read it
                    p.write_text(json.dumps(item_as_read(d)[0]))
                    read_stac_scene(p)
            except PansharpError as e:
                raise FailedValidation(f"Item {d.get('id')!r}: {e}") from None
        return True

    def process(self, **kwargs: Any) -> list[dict[str, Any]]:
        import pystac

        from .items import fuse_item

        out_dir = Path(kwargs.pop("output_dir", None) or self._workdir / "pansharp")
        options = {"cog": True, **kwargs}
        upload = self._upload and bool(self.payload.upload_options)
        derived = []
        for d in self.payload.items_as_dicts:
            try:
                item = fuse_item(d, out_dir, **options)
            except (PansharpError, UsageError) as e:
                raise PansharpError(f"Item {d.get('id')!r}: {e}") from None
            item.make_asset_hrefs_absolute()
            if upload:
                item = self.upload_item_assets_to_s3(item)
            derived.append(item.to_dict(include_self_link=False, transform_hrefs=False))
        pystac.ItemCollection([pystac.Item.from_dict(x) for x in derived])  # each one an Item, or an error here
        return derived


def main() -> None:
    """The ``pansharp-stac-task`` console script: ``stactask``'s command line for :class:`PansharpTask`."""
    PansharpTask.cli()
