"""gaf: the application layer: the ``gafdata`` command line, its sub-commands, the demo, the Hub client,
the dataset cards, the Ray fan-out engine and the evaluation of a trained policy.

It sits above every other package (gafdata -> gafsim -> gafmodel -> converters -> plugins -> gaf) and
nothing below imports it.
"""
