"""Converters: one package per source, each turning its recordings into the frame-pair format.

Every converter package exposes the same small interface (written out in :mod:`converters.options`),
used by ``gafdata convert`` (``gaf.commands.convert``):

- ``KIND``: short name (``pybullet``, ``ros``, ``lerobot``); ``DESCRIPTION``: one line for ``--help``.
- ``detect(inputs: list[str]) -> bool``: cheap check whether the inputs are of this kind.
- an options dataclass (frozen): :class:`converters.options.CommonOptions` as ``common`` plus its own
  fields; its :class:`~pathlib.Path` fields are the files the conversion reads.
- ``convert(inputs, out, options) -> Path``: write the dataset with :class:`gafdata.writer.FramePairWriter`.
- ``shards(inputs, options, parts) -> list[gafdata.shards.Shard]``: how ``--engine ray`` splits the
  inputs into units converted apart (without it: one per input); ``parts`` is about how many tasks run
  at once (PyBullet: one per episode folder; LeRobot: runs of episodes).
- ``converters.<kind>.cli``: ``add_arguments(group)`` (its own flags; names must not collide with another
  converter's; the shared ones, ``--out``, ``--dt-frames``, ``--images``, ``--overwrite``, ``--resume``,
  ``--workers``, are the application's) and ``options_from_args(args)``: the only converter code that
  sees argparse.

Top-level imports stay light (dataclasses, pathlib): heavy libraries are imported inside ``convert``.
"""
