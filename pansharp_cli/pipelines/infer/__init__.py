"""The pipeline behind ``pansharp infer``: :mod:`.request` (the typed request and the run),
:mod:`.scene` (one scene, window by window), :mod:`.batch` (folders and lists), :mod:`.shards` (``--shard``).

Its names load with their module, on first use: a request is built, and its look-ahead started
(:func:`.request.look_ahead`), before anything imports torch."""

from importlib import import_module

_WHERE = {"ListedScene": "batch", "SceneOutcome": "batch", "fuse_many": "batch", "is_pansharp_output": "batch",
          "list_scenes": "batch", "scene_inputs": "batch",
          "parse_shard": "shards", "select_shard": "shards", "shard_from_env": "shards", "shard_of": "shards",
          "InferRequest": "request", "InferResult": "request", "Reporter": "request", "run_infer": "request",
          "look_ahead": "request",
          "DEFAULT_WINDOW": "scene", "FuseReport": "scene", "fuse_files": "scene", "fuse_scene": "scene",
          "input_tags": "scene", "output_tags": "scene"}

__all__ = sorted(_WHERE)


def __getattr__(name: str):
    if name not in _WHERE:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(import_module(f"{__name__}.{_WHERE[name]}"), name)
