"""Sub-commands of the gafdata CLI (see :mod:`gaf.cli`); their shared argument types live in
:mod:`converters.cli` (:func:`~converters.cli.positive_int`, :func:`~converters.cli.size_wxh`)."""
