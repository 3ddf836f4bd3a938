"""The pipeline behind ``pansharp infer``: :mod:`.request` (the typed request and the run),
:mod:`.scene` (one scene, window by window), :mod:`.batch` (folders and lists), :mod:`.shards` (``--shard``)."""

from .batch import ListedScene, SceneOutcome, fuse_many, is_pansharp_output, list_scenes, scene_inputs
from .shards import parse_shard, select_shard, shard_from_env, shard_of
from .request import InferRequest, InferResult, Reporter, run_infer
from .scene import DEFAULT_WINDOW, FuseReport, fuse_files, fuse_scene, input_tags, output_tags

__all__ = ["DEFAULT_WINDOW", "FuseReport", "InferRequest", "InferResult", "ListedScene", "Reporter", "SceneOutcome",
           "fuse_files", "fuse_many", "fuse_scene", "input_tags", "is_pansharp_output", "list_scenes", "output_tags",
           "parse_shard", "run_infer", "scene_inputs", "select_shard", "shard_from_env", "shard_of"]
