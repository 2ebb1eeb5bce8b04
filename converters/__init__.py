"""Converters: one package per source, each turning its recordings into the frame-pair format.

Every converter package exposes the same small interface, used by ``gafdata convert``:

- ``KIND``: short name (``pybullet``, ``ros``, ``lerobot``); ``DESCRIPTION``: one line for ``--help``.
- ``detect(inputs: list[str]) -> bool``: cheap check whether the inputs are of this kind.
- ``add_arguments(group)``: its own ``gafdata convert`` options (argparse argument group). Option
  names must not collide with another converter's; shared ones (``--out``, ``--dt-frames``,
  ``--images``, ``--overwrite``, ``--workers``) are defined by ``gafdata.commands.convert``.
- ``convert(inputs, args) -> Path``: write the dataset with :class:`gafdata.writer.FramePairWriter`.
- optional ``shards(inputs, args, parts) -> list[gafdata.shards.Shard]``: how ``--engine ray`` splits the
  inputs into units converted apart (default: one per input); ``parts`` is about how many tasks run at
  once (PyBullet: one per episode folder; LeRobot: runs of episodes).

Top-level imports stay light (argparse, pathlib): heavy libraries are imported inside ``convert``.
"""
