"""Sub-commands of the gafdata CLI (see gafdata.cli)."""
